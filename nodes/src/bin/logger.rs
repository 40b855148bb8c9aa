//! The `logger` node; see `nodes::cli::logger`.

fn main() -> anyhow::Result<()> {
    nodes::cli::logger::main_from(std::env::args_os())
}
