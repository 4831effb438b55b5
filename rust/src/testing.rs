//! Helpers for the unit tests.

/// A reproducible stream of uniform numbers in [0, 1) (a 64-bit LCG's top
/// 53 bits): test clouds without a random-number crate in the library.
pub fn uniform(seed: u64) -> impl FnMut() -> f64 {
    let mut state = seed;
    move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    }
}
