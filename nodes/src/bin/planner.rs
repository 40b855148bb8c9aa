//! The `planner` node; see `nodes::cli::planner`.

fn main() -> std::process::ExitCode {
    nodes::exit_code(nodes::cli::planner::main_from(std::env::args_os()))
}
