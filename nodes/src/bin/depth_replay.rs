//! The `depth_replay` node; see `nodes::cli::depth_replay`.

fn main() -> anyhow::Result<()> {
    nodes::cli::depth_replay::main_from(std::env::args_os())
}
