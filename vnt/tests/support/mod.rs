//! Helpers shared by `vnt`'s integration tests (each test file is its own crate and takes
//! this module with `mod support;`).

/// The `[stack]` table and a sim camera node, as every test manifest starts.
pub fn stack_with_camera(stack: &str, world: &str, idle_hz: u32, extra_stack: &str) -> String {
    let vnt = env!("CARGO_BIN_EXE_vnt");
    format!(
        r#"
[stack]
name = "{stack}"
external = ["robot/action", "robot/reset"]
{extra_stack}
[[node]]
name = "cam"
cmd = "{vnt}"
args = ["node", "sim_camera", "--world", "{world}", "--idle-hz", "{idle_hz}"]
publishes = ["camera/depth", "robot/pose", "controller/episodes"]
subscribes = ["robot/action", "robot/reset"]
"#
    )
}

/// An empty directory under the system's temp directory, named `name` (what an earlier run
/// left there is removed first).
pub fn fresh_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("tmp");
    dir
}
