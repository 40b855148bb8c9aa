//! The `bridge` node; see `nodes::cli::bridge`.

fn main() -> anyhow::Result<()> {
    nodes::cli::bridge::main_from(std::env::args_os())
}
