//! The `encoder` node; see `nodes::cli::encoder`.

fn main() -> anyhow::Result<()> {
    nodes::cli::encoder::main_from(std::env::args_os())
}
