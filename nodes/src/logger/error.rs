//! What goes wrong with a log file.

#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("{path}: {msg}")]
    File { path: String, msg: String },
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
}
