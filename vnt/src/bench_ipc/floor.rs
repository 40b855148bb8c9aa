//! The floor of a local hop: two processes sharing one page, the receiver either asleep on
//! a futex (what any event-driven hand-over pays) or spinning on the counter (what polling
//! pays).

use std::fs::File;
use std::path::Path;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::time::Duration;

pub use transport::trace::mono_ns;

/// Pins the calling thread (and the threads it starts later) to one CPU, so that publisher
/// and subscriber sit on two cores in every run and the floor and the transports are timed
/// alike. False when the CPU does not exist or the call is refused.
pub fn pin_to_cpu(cpu: usize) -> bool {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET stays within it for cpu < CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if cpu >= libc::CPU_SETSIZE as usize {
            return false;
        }
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

/// What the two sides share: a message counter (the futex word) and the stamp of the latest
/// message. A stamp of 0 marks a warm-up message.
#[repr(C)]
struct Page {
    seq: AtomicU32,
    stamp_ns: AtomicU64,
}

/// One shared page, mapped from a file in `/dev/shm` that the publisher creates.
pub struct Shared {
    ptr: *mut Page,
    _file: File,
}

const PAGE: usize = 4096;

impl Shared {
    pub fn create(path: &Path) -> anyhow::Result<Self> {
        let file = std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(true).open(path)?;
        file.set_len(PAGE as u64)?;
        Self::map(file, path)
    }

    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let file = std::fs::OpenOptions::new().read(true).write(true).open(path)?;
        Self::map(file, path)
    }

    fn map(file: File, path: &Path) -> anyhow::Result<Self> {
        use std::os::fd::AsRawFd;
        // SAFETY: a fresh shared mapping of a file at least one page long; checked below.
        let p = unsafe { libc::mmap(std::ptr::null_mut(), PAGE, libc::PROT_READ | libc::PROT_WRITE, libc::MAP_SHARED, file.as_raw_fd(), 0) };
        anyhow::ensure!(p != libc::MAP_FAILED, "{}: mmap: {}", path.display(), std::io::Error::last_os_error());
        Ok(Self { ptr: p.cast(), _file: file })
    }

    fn page(&self) -> &Page {
        // SAFETY: the mapping is page-aligned, a page long and lives as long as `self`; the
        // fields are atomics, so both processes may touch them at once.
        unsafe { &*self.ptr }
    }

    /// Publishes a message stamped `stamp_ns`; `wake` also wakes a receiver asleep on the futex.
    pub fn send(&self, stamp_ns: u64, wake: bool) {
        let p = self.page();
        p.stamp_ns.store(stamp_ns, Ordering::Release);
        p.seq.fetch_add(1, Ordering::Release);
        if wake {
            // SAFETY: FUTEX_WAKE on a valid, aligned u32 in shared memory.
            unsafe { libc::syscall(libc::SYS_futex, &p.seq as *const AtomicU32, libc::FUTEX_WAKE, 1, std::ptr::null::<libc::timespec>()) };
        }
    }

    /// The latest (seq, stamp) pair, read consistently.
    fn read(&self) -> (u32, u64) {
        let p = self.page();
        loop {
            let s = p.seq.load(Ordering::Acquire);
            let t = p.stamp_ns.load(Ordering::Acquire);
            if p.seq.load(Ordering::Acquire) == s {
                return (s, t);
            }
        }
    }

    /// Waits for a message newer than `last`, asleep on the futex (`spin` false) or spinning,
    /// for at most about `timeout`. Returns the new (seq, stamp) and when it was seen.
    pub fn recv(&self, last: u32, spin: bool, timeout: Duration) -> Option<(u32, u64, u64)> {
        let p = self.page();
        let t0 = mono_ns();
        let limit = timeout.as_nanos() as u64;
        let mut turns = 0u32;
        loop {
            if p.seq.load(Ordering::Acquire) != last {
                let seen = mono_ns();
                let (s, t) = self.read();
                return Some((s, t, seen));
            }
            if spin {
                turns = turns.wrapping_add(1);
                if turns.is_multiple_of(4096) && mono_ns() - t0 > limit {
                    return None;
                }
                std::hint::spin_loop();
            } else {
                let ts = libc::timespec { tv_sec: 0, tv_nsec: 100_000_000 };
                // SAFETY: FUTEX_WAIT on a valid, aligned u32 in shared memory; it returns at
                // once if the word is no longer `last`.
                unsafe { libc::syscall(libc::SYS_futex, &p.seq as *const AtomicU32, libc::FUTEX_WAIT, last, &ts as *const libc::timespec) };
                if mono_ns() - t0 > limit {
                    return None;
                }
            }
        }
    }
}

impl Drop for Shared {
    fn drop(&mut self) {
        // SAFETY: unmaps exactly the mapping made in `map`.
        unsafe { libc::munmap(self.ptr.cast(), PAGE) };
    }
}
