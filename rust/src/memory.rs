//! Large zeroed buffers backed by transparent huge pages where Linux offers
//! them ("madvise" mode, the common default).
//!
//! A build writes a few hundred bytes per particle into fresh memory; with
//! 4 KiB pages that is one page fault per 4 KiB, and on a virtual machine the
//! faults of two threads contend in the kernel (its memory-cgroup
//! accounting), which held the two-thread build back. Asking for 2 MiB pages
//! cuts the faults 512-fold. The advice changes where the bytes live, never
//! their values.

/// Buffers below this size are left to the allocator as they are.
const ADVISE_MIN: usize = 8 << 20;

/// Bytes in a transparent huge page on x86_64 and aarch64 Linux.
const HUGE_PAGE: usize = 2 << 20;

/// `vec![T::default(); n]` (for the primitive zeros the allocator hands out
/// untouched zeroed memory), with its whole 2 MiB-aligned interior advised
/// as huge pages before anything is written there.
pub fn zeroed<T: Clone + Default>(n: usize) -> Vec<T> {
    let v = vec![T::default(); n];
    advise_huge(v.as_ptr() as usize, n * std::mem::size_of::<T>());
    v
}

/// `vec![value; n]`, advised like [`zeroed`] before it is filled.
pub fn filled<T: Clone>(n: usize, value: T) -> Vec<T> {
    let mut v = with_capacity(n);
    v.resize(n, value);
    v
}

/// `Vec::with_capacity(n)`, advised like [`zeroed`].
pub fn with_capacity<T>(n: usize) -> Vec<T> {
    let v = Vec::with_capacity(n);
    advise_huge(v.as_ptr() as usize, n * std::mem::size_of::<T>());
    v
}

#[cfg(target_os = "linux")]
fn advise_huge(addr: usize, bytes: usize) {
    use std::ffi::{c_int, c_void};
    extern "C" {
        fn madvise(addr: *mut c_void, len: usize, advice: c_int) -> c_int;
    }
    const MADV_HUGEPAGE: c_int = 14;
    if bytes < ADVISE_MIN {
        return;
    }
    let start = addr.next_multiple_of(HUGE_PAGE);
    let end = (addr + bytes) / HUGE_PAGE * HUGE_PAGE;
    if end > start {
        // SAFETY: [start, end) lies inside the live allocation just made;
        // MADV_HUGEPAGE changes no contents and its failure (e.g. huge pages
        // disabled) is harmless, so the result is ignored
        unsafe {
            madvise(start as *mut c_void, end - start, MADV_HUGEPAGE);
        }
    }
}

#[cfg(not(target_os = "linux"))]
fn advise_huge(_addr: usize, _bytes: usize) {}
