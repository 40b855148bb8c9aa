//! The `sim_camera` node; see `nodes::cli::sim_camera`.

fn main() -> std::process::ExitCode {
    nodes::exit_code(nodes::cli::sim_camera::main_from(std::env::args_os()))
}
