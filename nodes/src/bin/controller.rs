//! The `controller` node; see `nodes::cli::controller`.

fn main() -> anyhow::Result<()> {
    nodes::cli::controller::main_from(std::env::args_os())
}
