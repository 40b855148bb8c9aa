//! The `planner` node; see `nodes::cli::planner`.

fn main() -> anyhow::Result<()> {
    nodes::cli::planner::main_from(std::env::args_os())
}
