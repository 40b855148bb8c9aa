//! The `sim_camera` node; see `nodes::cli::sim_camera`.

fn main() -> anyhow::Result<()> {
    nodes::cli::sim_camera::main_from(std::env::args_os())
}
