//! The `depth_replay` node; see `nodes::cli::depth_replay`.

fn main() -> std::process::ExitCode {
    nodes::exit_code(nodes::cli::depth_replay::main_from(std::env::args_os()))
}
