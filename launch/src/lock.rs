//! One launcher per node of a stack on a host: an exclusive `flock` on a file named after
//! the stack and the node. A second launch that would start a node already running (a
//! relaunch beside orphans, the same manifest twice) is refused and told who holds it;
//! two manifests that compose one stack from different nodes run side by side. The kernel
//! drops a lock when its last holder closes it (a SIGKILLed launcher and its sentinel
//! included), so a lock never outlives the nodes it guards.

use std::io::{Read, Seek, Write};
use std::os::fd::{AsRawFd, RawFd};
use std::path::PathBuf;
use std::time::{Duration, Instant};

pub struct StackLock {
    files: Vec<(std::fs::File, PathBuf)>,
}

/// Released locks remove their files (a stack name leaves nothing behind in the temporary
/// directory): a holder that took a file which was removed meanwhile sees that it no longer
/// is the file at the path, and takes the new one.
impl Drop for StackLock {
    fn drop(&mut self) {
        for (_, path) in &self.files {
            let _ = std::fs::remove_file(path);
        }
    }
}

/// Whether `file` is still the file at `path` (not removed or replaced since it was opened).
fn still_at(file: &std::fs::File, path: &std::path::Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Where the lock of node `node` of `stack` lives.
pub fn path_of(stack: &str, node: &str) -> PathBuf {
    std::env::temp_dir().join(format!("vnt-stack-{stack}.{node}.lock"))
}

#[derive(Debug, thiserror::Error)]
pub enum LockError {
    #[error("node {node:?} of stack {stack:?} is already running on this host ({holder}); stop that launch first, or give this one another stack.name")]
    Held { stack: String, node: String, holder: String },
    #[error("stack lock {path}: {source}")]
    Io { path: String, source: std::io::Error },
}

/// How long a launch waits for a dead launcher's sentinel to stop the nodes it left (it
/// holds their locks until they are gone: SIGTERM, the grace period, SIGKILL).
const DEAD_HOLDER_WAIT: Duration = Duration::from_secs(30);

fn try_lock(file: &std::fs::File) -> std::io::Result<bool> {
    // SAFETY: flock(2) on a descriptor we own.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
        return Ok(true);
    }
    let e = std::io::Error::last_os_error();
    if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
        Ok(false)
    } else {
        Err(e)
    }
}

/// The launcher pid a lock file names, if that process is gone.
fn dead_launcher(text: &str) -> bool {
    let pid = text.lines().find_map(|l| l.strip_prefix("launcher pid ")).and_then(|p| p.trim().parse::<i32>().ok());
    // SAFETY: kill(2) with signal 0 only checks for existence.
    pid.is_some_and(|p| unsafe { libc::kill(p, 0) } != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH))
}

impl StackLock {
    /// Takes the locks of `nodes` of `stack`, or says who holds one. `about` is written into
    /// the files for the next launcher's message (the manifest, say).
    pub fn acquire(stack: &str, nodes: &[&str], about: &str) -> Result<Self, LockError> {
        let mut files = vec![];
        let since = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        let text = format!("launcher pid {}\nstarted {} (unix time)\n{about}\n", std::process::id(), since);
        for node in nodes {
            let path = path_of(stack, node);
            let io = |source| LockError::Io { path: path.display().to_string(), source };
            let open = || std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path);
            let mut file = open().map_err(io)?;
            let t0 = Instant::now();
            loop {
                if try_lock(&file).map_err(io)? {
                    if still_at(&file, &path) {
                        break;
                    }
                    // Its holder released and removed it after we opened it.
                    file = open().map_err(io)?;
                    continue;
                }
                let mut holder = String::new();
                let _ = file.rewind();
                let _ = file.read_to_string(&mut holder);
                if dead_launcher(&holder) && t0.elapsed() < DEAD_HOLDER_WAIT {
                    std::thread::sleep(Duration::from_millis(50));
                    continue;
                }
                let holder = holder.trim().replace('\n', ", ");
                let holder = if holder.is_empty() { format!("lock {}", path.display()) } else { format!("{holder}; lock {}", path.display()) };
                return Err(LockError::Held { stack: stack.to_string(), node: node.to_string(), holder });
            }
            file.set_len(0).and_then(|()| file.rewind()).and_then(|()| file.write_all(text.as_bytes())).map_err(io)?;
            files.push((file, path));
        }
        Ok(Self { files })
    }

    pub fn raw_fds(&self) -> Vec<RawFd> {
        self.files.iter().map(|(f, _)| f.as_raw_fd()).collect()
    }
}
