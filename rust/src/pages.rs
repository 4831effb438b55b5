//! Fresh memory faulted in a range at a time.
//!
//! A new output array (`vec![0.0; n]`, served by fresh zero pages) costs the
//! kernel one page fault per 4 KiB page on first write: on the development
//! VM a quarter of a stencil build's time. Asking for a chunk's whole range
//! at once (Linux's `MADV_POPULATE_WRITE`) takes the same pages without a
//! trap per page; each thread does it for the chunk it is about to write.

/// Fault in the whole pages under `buf` for writing, in one call; an advice:
/// where the kernel does not know it (before Linux 5.14), or off Linux,
/// nothing happens and the writes fault the pages in as before.
pub fn populate<T>(buf: &mut [T]) {
    #[cfg(target_os = "linux")]
    {
        use std::ffi::{c_int, c_void};
        extern "C" {
            fn madvise(addr: *mut c_void, len: usize, advice: c_int) -> c_int;
        }
        const MADV_POPULATE_WRITE: c_int = 23;
        const PAGE: usize = 4096;
        let start = buf.as_mut_ptr() as usize;
        let end = start + std::mem::size_of_val(buf);
        let (a, b) = (start.next_multiple_of(PAGE), end / PAGE * PAGE);
        if b > a {
            // SAFETY: [a, b) lies inside `buf`, which this call borrows
            // mutably; the advice only faults in pages (their contents stay)
            unsafe {
                madvise(a as *mut c_void, b - a, MADV_POPULATE_WRITE);
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = buf;
}

#[cfg(test)]
mod tests {
    use super::populate;

    /// The advice leaves every value as it was: written data, fresh zeros,
    /// odd offsets and lengths, empty slices.
    #[test]
    fn populating_keeps_the_contents() {
        let mut data: Vec<f64> = (0..100_000).map(|i| i as f64 * 0.5).collect();
        populate(&mut data[3..77_777]);
        assert!(data.iter().enumerate().all(|(i, &x)| x == i as f64 * 0.5));
        let mut fresh = vec![0u32; 3_000_001];
        populate(&mut fresh[1..]);
        populate(&mut fresh[..0]);
        assert!(fresh.iter().all(|&x| x == 0));
        let mut grown: Vec<u32> = Vec::with_capacity(1 << 20);
        populate(grown.spare_capacity_mut());
        grown.extend(0..1 << 20);
        assert!(grown.iter().enumerate().all(|(i, &x)| x == i as u32));
    }
}
