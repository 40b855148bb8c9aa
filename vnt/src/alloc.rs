//! The process's allocator policy. Burn flex allocates a fresh buffer for nearly every tensor
//! op, and a training step frees and allocates the same few hundred sizes (up to the 30 MB
//! of a batch's patch tokens) every step. glibc serves blocks over its adaptive mmap
//! threshold with fresh mappings and gives freed heap back to the kernel, so the kernel
//! zeroes every such page again on its first touch. Fixing both thresholds keeps freed
//! memory for the next step. `VNT_MALLOC=default` keeps glibc's own settings.

/// The largest mmap threshold glibc accepts on 64-bit targets (`DEFAULT_MMAP_THRESHOLD_MAX`).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const MMAP_THRESHOLD_BYTES: libc::c_int = 32 * 1024 * 1024;
/// Free memory at the top of the heap is returned to the kernel only past this much.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const TRIM_THRESHOLD_BYTES: libc::c_int = 1 << 30;

/// Applies the policy unless `VNT_MALLOC=default`; returns whether it did.
pub fn keep_freed_memory() -> bool {
    if std::env::var("VNT_MALLOC").is_ok_and(|v| v == "default") {
        return false;
    }
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes glibc's tuning parameters; it is called before any
        // other thread of this process exists.
        unsafe { libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1 && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1 }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
