//! A doorbell per iceoryx2 topic: one shared page holding a ring counter and a count of
//! sleepers. A publisher rings after sending (an atomic add, and a `FUTEX_WAKE` only while
//! someone sleeps); a context sleeps on the bells of all its topics at once with
//! `futex_waitv`. iceoryx2's own events send a datagram per listener instead, a `sendto`
//! that costs more than the rest of the hop.

use crate::{Result, TransportError};
use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

#[repr(C)]
struct Page {
    rings: AtomicU32,
    sleepers: AtomicU32,
}

const PAGE: usize = 4096;

/// One topic's doorbell, mapped from `/dev/shm/vnt_<stack>.bell.<topic>`.
pub(crate) struct Bell {
    page: *mut Page,
}

/// The file of a topic's bell. A stack name holds no `.`, so `vnt_<stack>.bell.` belongs to
/// one stack only; `/` in a topic becomes `:` (two topics that then collide share a bell,
/// which only wakes their waiters spuriously).
pub(crate) fn bell_path(stack: &str, topic: &str) -> PathBuf {
    PathBuf::from(format!("/dev/shm/{}{}", bell_prefix(stack), topic.replace('/', ":")))
}

pub(crate) fn bell_prefix(stack: &str) -> String {
    format!("vnt_{stack}.bell.")
}

impl Bell {
    pub fn open(stack: &str, topic: &str) -> Result<Self> {
        let path = bell_path(stack, topic);
        let io = |e: std::io::Error| TransportError::Topic { topic: topic.to_string(), msg: format!("doorbell {}: {e}", path.display()) };
        let file = std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(io)?;
        // Every opener sets the same length; a new file's page reads as zeros.
        file.set_len(PAGE as u64).map_err(io)?;
        // SAFETY: a shared mapping of a file one page long, checked below; the file may close
        // after mapping.
        let p = unsafe { libc::mmap(std::ptr::null_mut(), PAGE, libc::PROT_READ | libc::PROT_WRITE, libc::MAP_SHARED, file.as_raw_fd(), 0) };
        if p == libc::MAP_FAILED {
            return Err(TransportError::Ipc { what: "doorbell mmap", source: std::io::Error::last_os_error().into() });
        }
        Ok(Self { page: p.cast() })
    }

    fn page(&self) -> &Page {
        // SAFETY: page-aligned, a page long, mapped for as long as `self` lives; both fields
        // are atomics shared with other processes.
        unsafe { &*self.page }
    }

    /// The ring count: a waiter compares it with the count it last saw, then sleeps on it.
    pub fn rings(&self) -> u32 {
        self.page().rings.load(Ordering::SeqCst)
    }

    /// Rings after a sample was sent: sleepers wake, everyone else sees a new count.
    pub fn ring(&self) {
        let p = self.page();
        p.rings.fetch_add(1, Ordering::SeqCst);
        if p.sleepers.load(Ordering::SeqCst) > 0 {
            // SAFETY: FUTEX_WAKE on an aligned u32 in shared memory (not FUTEX_PRIVATE: the
            // sleepers are other processes).
            unsafe { libc::syscall(libc::SYS_futex, &p.rings as *const AtomicU32, libc::FUTEX_WAKE, i32::MAX, std::ptr::null::<libc::timespec>()) };
        }
    }

    fn sleepers(&self) -> &AtomicU32 {
        &self.page().sleepers
    }

    fn word(&self) -> *const AtomicU32 {
        &self.page().rings
    }
}

impl Drop for Bell {
    fn drop(&mut self) {
        // SAFETY: unmaps exactly the mapping made in `open`.
        unsafe { libc::munmap(self.page.cast(), PAGE) };
    }
}

/// The kernel's `struct futex_waitv`.
#[repr(C)]
struct FutexWaitv {
    val: u64,
    uaddr: u64,
    flags: u32,
    reserved: u32,
}

const FUTEX2_SIZE_U32: u32 = 0x02;

/// Busy-polls until one of `bells` rings past the count given with it (true), or `timeout`
/// passes (false): `sleep_on` for a waiter whose latency is worth a core.
pub(crate) fn spin_on(bells: &[(&Bell, u32)], timeout: Duration) -> bool {
    let deadline = std::time::Instant::now() + timeout;
    let mut turns = 0u32;
    loop {
        if bells.iter().any(|(b, seen)| b.rings() != *seen) {
            return true;
        }
        turns = turns.wrapping_add(1);
        if turns.is_multiple_of(1024) && std::time::Instant::now() >= deadline {
            return false;
        }
        std::hint::spin_loop();
    }
}

/// Sleeps until one of `bells` rings past the count given with it, or `timeout` passes.
/// True when woken or when a count had already moved (the caller then looks at its queues).
pub(crate) fn sleep_on(bells: &[(&Bell, u32)], timeout: Duration) -> Result<bool> {
    for (b, _) in bells {
        b.sleepers().fetch_add(1, Ordering::SeqCst);
    }
    let waiters: Vec<FutexWaitv> =
        bells.iter().map(|(b, seen)| FutexWaitv { val: *seen as u64, uaddr: b.word() as u64, flags: FUTEX2_SIZE_U32, reserved: 0 }).collect();
    let mut now = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `now` is a valid timespec to write.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut now) };
    let ns = now.tv_nsec as u128 + timeout.as_nanos();
    let deadline = libc::timespec { tv_sec: now.tv_sec + (ns / 1_000_000_000) as libc::time_t, tv_nsec: (ns % 1_000_000_000) as libc::c_long };
    // SAFETY: `waiters` holds valid futex words for the call's duration; the deadline is
    // absolute on CLOCK_MONOTONIC, as futex_waitv takes it.
    let rc = unsafe {
        libc::syscall(libc::SYS_futex_waitv, waiters.as_ptr(), waiters.len() as u32, 0u32, &deadline as *const libc::timespec, libc::CLOCK_MONOTONIC)
    };
    let err = std::io::Error::last_os_error();
    for (b, _) in bells {
        b.sleepers().fetch_sub(1, Ordering::SeqCst);
    }
    if rc >= 0 {
        return Ok(true);
    }
    match err.raw_os_error() {
        // A count moved before the sleep: rung already.
        Some(libc::EAGAIN) => Ok(true),
        Some(libc::ETIMEDOUT) | Some(libc::EINTR) => Ok(false),
        _ => Err(TransportError::Ipc { what: "futex_waitv", source: err.into() }),
    }
}
