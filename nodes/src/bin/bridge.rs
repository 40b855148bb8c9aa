//! The `bridge` node; see `nodes::cli::bridge`.

fn main() -> std::process::ExitCode {
    nodes::exit_code(nodes::cli::bridge::main_from(std::env::args_os()))
}
