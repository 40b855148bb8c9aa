//! The `logger` node; see `nodes::cli::logger`.

fn main() -> std::process::ExitCode {
    nodes::exit_code(nodes::cli::logger::main_from(std::env::args_os()))
}
