//! The `encoder` node; see `nodes::cli::encoder`.

fn main() -> std::process::ExitCode {
    nodes::exit_code(nodes::cli::encoder::main_from(std::env::args_os()))
}
