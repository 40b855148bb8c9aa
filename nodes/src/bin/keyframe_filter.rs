//! The `keyframe_filter` node; see `nodes::cli::keyframe_filter`.

fn main() -> std::process::ExitCode {
    nodes::exit_code(nodes::cli::keyframe_filter::main_from(std::env::args_os()))
}
