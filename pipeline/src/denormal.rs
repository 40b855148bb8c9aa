//! Subnormal floats in training.
//!
//! A parameter whose gradient goes to zero leaves its AdamW moments decaying geometrically
//! (by beta_1 = 0.9 and beta_2 = 0.95 a step) into the subnormal range, and on x86 every
//! operation with a subnormal operand takes a slow microcode path. A poses-only run (its
//! keyframe features zeroed) went from 0.5-0.9 s a step to 2.4-3.3 s from step ~1,500 on this
//! 2-core machine, with 40% of the CPU idle; resumed with subnormals flushed, 0.5 s again.
//! Flushing them to zero, as GPU training does by default, changes nothing for values above
//! 1.2e-38 and keeps a run deterministic.

/// Sets flush-to-zero and denormals-are-zero on the calling thread and on every thread of
/// rayon's global pool (where the backend and the data-parallel workers compute). Returns
/// whether this CPU supports it (x86-64; elsewhere it changes nothing).
pub fn flush_subnormals() -> bool {
    let here = set_this_thread();
    rayon::broadcast(|_| {
        set_this_thread();
    });
    here
}

#[cfg(target_arch = "x86_64")]
fn set_this_thread() -> bool {
    // MXCSR bits 15 (FTZ) and 6 (DAZ). SSE2 is part of x86-64, so the register exists.
    const FTZ_DAZ: u32 = 0x8040;
    #[allow(deprecated)]
    // SAFETY: only the flush modes change; rounding and exception masks are kept.
    unsafe {
        std::arch::x86_64::_mm_setcsr(std::arch::x86_64::_mm_getcsr() | FTZ_DAZ);
    }
    true
}

#[cfg(not(target_arch = "x86_64"))]
fn set_this_thread() -> bool {
    false
}

#[cfg(test)]
mod tests {
    #[test]
    fn subnormals_are_flushed_on_every_pool_thread() {
        let tiny = std::hint::black_box(1.0e-39f32);
        assert!(tiny > 0.0 && !tiny.is_normal(), "the test value is subnormal");
        if !super::flush_subnormals() {
            return;
        }
        let scale = std::hint::black_box(0.5f32);
        assert_eq!(tiny * scale, 0.0, "calling thread");
        let flushed: Vec<bool> = rayon::broadcast(|_| std::hint::black_box(1.0e-39f32) * std::hint::black_box(0.5f32) == 0.0);
        assert!(flushed.iter().all(|&f| f), "{flushed:?}");
        // Normal values are untouched.
        assert_eq!(std::hint::black_box(3.0e-38f32) * scale, 1.5e-38);
    }
}
