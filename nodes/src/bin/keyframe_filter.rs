//! The `keyframe_filter` node; see `nodes::cli::keyframe_filter`.

fn main() -> anyhow::Result<()> {
    nodes::cli::keyframe_filter::main_from(std::env::args_os())
}
