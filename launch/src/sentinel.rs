//! A stack never outlives its launcher.
//!
//! The sentinel is a process forked by the launcher before any node starts. It holds the
//! read end of a pipe on which the launcher registers each node's process group as it
//! spawns it and forgets it once reaped. When the pipe closes (the launcher exited, was
//! SIGKILLed, or aborted) with groups still registered, the sentinel sends them SIGTERM,
//! waits up to the grace period, then SIGKILL. After a clean shutdown nothing is
//! registered and it exits at once. It also keeps the stack's lock files open, so a new
//! launch of the same nodes waits until the old ones are gone.
//!
//! The forked child runs only async-signal-safe system calls (fork from a process with
//! threads): `read`, `kill`, `nanosleep`, `write`, `_exit`. No allocation, no locks.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::time::Duration;

/// Groups a sentinel can hold: far more than any manifest has nodes.
const MAX_GROUPS: usize = 1024;
/// Lock descriptors it keeps.
const MAX_KEEP: usize = 256;

pub struct Sentinel {
    pid: libc::pid_t,
    tx: Option<OwnedFd>,
}

impl Sentinel {
    /// Forks the sentinel. `keep`: descriptors it holds open until it exits (the stack's
    /// locks).
    pub fn start(grace: Duration, keep: &[RawFd]) -> std::io::Result<Self> {
        if keep.len() > MAX_KEEP {
            return Err(std::io::Error::other(format!("a stack of more than {MAX_KEEP} nodes")));
        }
        let mut kept = [-1 as RawFd; MAX_KEEP];
        kept[..keep.len()].copy_from_slice(keep);
        let mut fds = [0 as RawFd; 2];
        // SAFETY: pipe2 writes two descriptors into the array we pass.
        if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        let grace_ms = grace.as_millis().min(24 * 3600 * 1000) as u64;
        // SAFETY: the child only makes async-signal-safe calls (see `watch`) and never
        // returns into Rust code of the parent.
        let pid = unsafe { libc::fork() };
        match pid {
            -1 => {
                let e = std::io::Error::last_os_error();
                // SAFETY: closing the two descriptors pipe2 just made.
                unsafe {
                    libc::close(fds[0]);
                    libc::close(fds[1]);
                }
                Err(e)
            }
            // SAFETY: in the forked child; `watch` never returns.
            0 => unsafe { watch(fds[0], fds[1], &kept[..keep.len()], grace_ms) },
            _ => {
                // SAFETY: the read end belongs to the child now; the write end is ours.
                unsafe { libc::close(fds[0]) };
                Ok(Self { pid, tx: Some(unsafe { OwnedFd::from_raw_fd(fds[1]) }) })
            }
        }
    }

    /// A node's process group, to be stopped if the launcher dies.
    pub fn register(&self, pgid: u32) {
        self.send(pgid as i32);
    }

    /// A group that was reaped: its id may be reused by another process.
    pub fn forget(&self, pgid: u32) {
        self.send(-(pgid as i32));
    }

    fn send(&self, v: i32) {
        let Some(fd) = &self.tx else { return };
        let b = v.to_le_bytes();
        // Four bytes to a pipe are written atomically or not at all. A dead sentinel gives
        // EPIPE (SIGPIPE is ignored in Rust binaries): nothing else to do then.
        // SAFETY: writing from a live buffer to our own descriptor.
        let _ = unsafe { libc::write(fd.as_raw_fd(), b.as_ptr().cast(), 4) };
    }
}

impl Drop for Sentinel {
    fn drop(&mut self) {
        drop(self.tx.take());
        let mut status = 0;
        // SAFETY: reaping our own child.
        unsafe { libc::waitpid(self.pid, &mut status, 0) };
    }
}

/// The sentinel's whole life. Async-signal-safe calls only.
unsafe fn watch(rx: RawFd, tx: RawFd, keep: &[RawFd], grace_ms: u64) -> ! {
    // SAFETY: raw system calls on descriptors and process groups this process owns.
    unsafe {
        libc::close(tx);
        // A terminal's signals are for the launcher, which stops the stack in order; the
        // sentinel acts only once the launcher is gone.
        for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP, libc::SIGQUIT] {
            libc::signal(sig, libc::SIG_IGN);
        }
        libc::prctl(libc::PR_SET_NAME, c"vnt-sentinel".as_ptr() as libc::c_ulong, 0, 0, 0);
        // Hold nothing of the launcher's but the pipe and the locks: other descriptors
        // (another stack's pipes in a test process, sockets) must close when their owners
        // close them. Moved above every descriptor in use first, then down into 3, 4, ...
        let n = keep.len() + 1;
        let mut high = [-1 as RawFd; MAX_KEEP + 1];
        for (i, &fd) in std::iter::once(&rx).chain(keep).enumerate() {
            // The lowest free descriptor at or above the destinations 3..3+n.
            high[i] = libc::fcntl(fd, libc::F_DUPFD, 3 + n as RawFd);
        }
        for (i, &fd) in high[..n].iter().enumerate() {
            libc::dup2(fd, 3 + i as RawFd);
        }
        let first_free = 3 + n as u32;
        if libc::syscall(libc::SYS_close_range, first_free, u32::MAX, 0u32) != 0 {
            for fd in first_free as RawFd..65_536 {
                libc::close(fd);
            }
        }
        let rx_at = 3;
        let mut groups = [0i32; MAX_GROUPS];
        loop {
            let mut b = [0u8; 4];
            let n = libc::read(rx_at, b.as_mut_ptr().cast(), 4);
            if n == 4 {
                let v = i32::from_le_bytes(b);
                if v > 0 {
                    if let Some(slot) = groups.iter_mut().find(|g| **g == 0) {
                        *slot = v;
                    }
                } else if let Some(slot) = groups.iter_mut().find(|g| **g == -v) {
                    *slot = 0;
                }
                continue;
            }
            if n < 0 && *libc::__errno_location() == libc::EINTR {
                continue;
            }
            break;
        }
        let alive = |g: i32| g > 0 && libc::kill(-g, 0) == 0;
        if groups.iter().any(|&g| alive(g)) {
            let msg = b"launch: the launcher is gone; the sentinel is stopping the nodes it left\n";
            libc::write(2, msg.as_ptr().cast(), msg.len());
            for &g in groups.iter().filter(|&&g| g > 0) {
                libc::kill(-g, libc::SIGTERM);
            }
            let step = libc::timespec { tv_sec: 0, tv_nsec: 20_000_000 };
            let mut waited = 0;
            while waited < grace_ms && groups.iter().any(|&g| alive(g)) {
                libc::nanosleep(&step, std::ptr::null_mut());
                waited += 20;
            }
            for &g in groups.iter().filter(|&&g| g > 0) {
                libc::kill(-g, libc::SIGKILL);
            }
        }
        libc::_exit(0)
    }
}
