//! The `controller` node; see `nodes::cli::controller`.

fn main() -> std::process::ExitCode {
    nodes::exit_code(nodes::cli::controller::main_from(std::env::args_os()))
}
