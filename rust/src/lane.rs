//! `W` f64 lanes, one per particle, for [`crate::moments::lanes`], the volume
//! estimate and the explicit step: the same IEEE operations as scalar Rust on
//! each lane (no fused multiply-add, no reordering), so a lane's result has
//! the bits of the one-particle code, whatever the width.
//!
//! Three implementations: [`Portable`] (plain arrays of any width; what any
//! CPU runs) and, on x86_64 and inside the crate only, `Avx` (four lanes in
//! one 256-bit register) and `Avx512` (eight lanes in one 512-bit register). The compiler does not
//! turn the portable lane loops into wide instructions by itself (it
//! vectorises across the dimensions instead), hence the explicit types.

/// The operations the lane code needs, on `W` lanes.
pub trait Lane<const W: usize>: Copy {
    fn splat(x: f64) -> Self;
    fn from_array(a: [f64; W]) -> Self;
    /// `W` consecutive values from `p`.
    ///
    /// # Safety
    /// `p..p + W` must be readable.
    unsafe fn load(p: *const f64) -> Self;
    /// `[*origin.add(idx[0]), ..., *origin.add(idx[W - 1])]` (plain loads).
    ///
    /// # Safety
    /// `idx..idx + W` must be readable, each `origin + idx[k]` a readable f64
    /// (the pointer arithmetic wraps: `origin` itself may lie outside the
    /// data), and every `idx[k] < 2^31` (the AVX gathers take signed 32-bit
    /// offsets).
    unsafe fn gather(origin: *const f64, idx: *const u32) -> Self;
    fn to_array(self) -> [f64; W];
    fn add(self, b: Self) -> Self;
    fn sub(self, b: Self) -> Self;
    fn mul(self, b: Self) -> Self;
    fn div(self, b: Self) -> Self;
    fn neg(self) -> Self;
    fn abs(self) -> Self;
    /// `self.min(b)` for non-NaN operands.
    fn min(self, b: Self) -> Self;
    /// `self.max(b)` where `self` is never NaN: a NaN `b` gives `self`, as f64::max.
    fn max(self, b: Self) -> Self;
    /// Lane-wise `self > b` as a mask (all ones / zero).
    fn gt(self, b: Self) -> Self;
    /// Lane-wise `self == b` as a mask.
    fn eq(self, b: Self) -> Self;
    /// Lane-wise `self.is_nan()` as a mask.
    fn is_nan(self) -> Self;
    /// `if mask { a } else { b }` per lane.
    fn select(mask: Self, a: Self, b: Self) -> Self;
    /// `mask_a | mask_b`.
    fn or(self, b: Self) -> Self;
    /// 2^-k per lane, for `t = ROUND + k` exactly (k an integer, ROUND = 1.5 * 2^52):
    /// `f64::from_bits((1023 - (bits(t) - bits(ROUND))) << 52)`.
    fn pow2_neg_from_rounded(t: Self, round: Self) -> Self;
}

/// `W` lanes as a plain array.
#[derive(Clone, Copy, Debug)]
pub struct Portable<const W: usize>(pub [f64; W]);

#[inline(always)]
fn mask(b: bool) -> f64 {
    f64::from_bits(if b { u64::MAX } else { 0 })
}

#[inline(always)]
fn truth(m: f64) -> bool {
    m.to_bits() != 0
}

macro_rules! lanewise {
    ($a:expr, $b:expr, |$x:ident, $y:ident| $e:expr) => {{
        let (a, b) = ($a.0, $b.0);
        Portable(std::array::from_fn(|l| {
            let ($x, $y) = (a[l], b[l]);
            $e
        }))
    }};
}

impl<const W: usize> Lane<W> for Portable<W> {
    #[inline(always)]
    fn splat(x: f64) -> Self {
        Portable([x; W])
    }
    #[inline(always)]
    fn from_array(a: [f64; W]) -> Self {
        Portable(a)
    }
    #[inline(always)]
    unsafe fn load(p: *const f64) -> Self {
        // SAFETY: the caller's
        Portable(unsafe { std::ptr::read_unaligned(p as *const [f64; W]) })
    }
    #[inline(always)]
    unsafe fn gather(origin: *const f64, idx: *const u32) -> Self {
        // SAFETY: the caller's
        unsafe {
            let i = std::ptr::read_unaligned(idx as *const [u32; W]);
            Portable(i.map(|k| *origin.wrapping_add(k as usize)))
        }
    }
    #[inline(always)]
    fn to_array(self) -> [f64; W] {
        self.0
    }
    #[inline(always)]
    fn add(self, b: Self) -> Self {
        lanewise!(self, b, |x, y| x + y)
    }
    #[inline(always)]
    fn sub(self, b: Self) -> Self {
        lanewise!(self, b, |x, y| x - y)
    }
    #[inline(always)]
    fn mul(self, b: Self) -> Self {
        lanewise!(self, b, |x, y| x * y)
    }
    #[inline(always)]
    fn div(self, b: Self) -> Self {
        lanewise!(self, b, |x, y| x / y)
    }
    #[inline(always)]
    fn neg(self) -> Self {
        Portable(self.0.map(|x| -x))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Portable(self.0.map(f64::abs))
    }
    #[inline(always)]
    fn min(self, b: Self) -> Self {
        lanewise!(self, b, |x, y| x.min(y))
    }
    #[inline(always)]
    fn max(self, b: Self) -> Self {
        lanewise!(self, b, |x, y| x.max(y))
    }
    #[inline(always)]
    fn gt(self, b: Self) -> Self {
        lanewise!(self, b, |x, y| mask(x > y))
    }
    #[inline(always)]
    fn eq(self, b: Self) -> Self {
        lanewise!(self, b, |x, y| mask(x == y))
    }
    #[inline(always)]
    fn is_nan(self) -> Self {
        Portable(self.0.map(|x| mask(x.is_nan())))
    }
    #[inline(always)]
    fn select(m: Self, a: Self, b: Self) -> Self {
        Portable(std::array::from_fn(|l| {
            if truth(m.0[l]) {
                a.0[l]
            } else {
                b.0[l]
            }
        }))
    }
    #[inline(always)]
    fn or(self, b: Self) -> Self {
        lanewise!(self, b, |x, y| f64::from_bits(x.to_bits() | y.to_bits()))
    }
    #[inline(always)]
    fn pow2_neg_from_rounded(t: Self, round: Self) -> Self {
        lanewise!(t, round, |x, r| {
            let k = (x.to_bits() as i64) - (r.to_bits() as i64);
            f64::from_bits(((1023 - k) as u64) << 52)
        })
    }
}

// Crate-private: their methods run AVX2 / AVX-512 instructions without a
// check, so only code behind the operators' runtime detection may name them
// (a public safe `Avx512::splat` would be undefined behaviour on other CPUs).
#[cfg(target_arch = "x86_64")]
pub(crate) use avx::Avx;
#[cfg(target_arch = "x86_64")]
pub(crate) use avx512::Avx512;

#[cfg(target_arch = "x86_64")]
mod avx {
    use super::Lane;
    use std::arch::x86_64::*;

    /// Four lanes in one AVX register. Only for code that runs after a
    /// successful AVX2 check and is compiled with `target_feature = "avx2"`
    /// (every method is inlined into such a caller).
    #[derive(Clone, Copy, Debug)]
    pub struct Avx(__m256d);

    // SAFETY (every block below): an `Avx` exists only inside functions the
    // operators call after `is_x86_feature_detected!("avx2")`.
    impl Lane<4> for Avx {
        #[inline(always)]
        fn splat(x: f64) -> Self {
            Avx(unsafe { _mm256_set1_pd(x) })
        }
        #[inline(always)]
        fn from_array(a: [f64; 4]) -> Self {
            Avx(unsafe { _mm256_loadu_pd(a.as_ptr()) })
        }
        #[inline(always)]
        unsafe fn load(p: *const f64) -> Self {
            // SAFETY: the caller's
            Avx(unsafe { _mm256_loadu_pd(p) })
        }
        #[inline(always)]
        unsafe fn gather(origin: *const f64, idx: *const u32) -> Self {
            // SAFETY: the caller's (offsets below 2^31, each address readable)
            Avx(unsafe {
                let i = _mm_loadu_si128(idx as *const __m128i);
                _mm256_i32gather_pd::<8>(origin, i)
            })
        }
        #[inline(always)]
        fn to_array(self) -> [f64; 4] {
            let mut a = [0.0; 4];
            unsafe { _mm256_storeu_pd(a.as_mut_ptr(), self.0) };
            a
        }
        #[inline(always)]
        fn add(self, b: Self) -> Self {
            Avx(unsafe { _mm256_add_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn sub(self, b: Self) -> Self {
            Avx(unsafe { _mm256_sub_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn mul(self, b: Self) -> Self {
            Avx(unsafe { _mm256_mul_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn div(self, b: Self) -> Self {
            Avx(unsafe { _mm256_div_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn neg(self) -> Self {
            Avx(unsafe { _mm256_xor_pd(self.0, _mm256_set1_pd(-0.0)) })
        }
        #[inline(always)]
        fn abs(self) -> Self {
            Avx(unsafe { _mm256_andnot_pd(_mm256_set1_pd(-0.0), self.0) })
        }
        #[inline(always)]
        fn min(self, b: Self) -> Self {
            Avx(unsafe { _mm256_min_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn max(self, b: Self) -> Self {
            // maxpd returns its second operand when either is NaN
            Avx(unsafe { _mm256_max_pd(b.0, self.0) })
        }
        #[inline(always)]
        fn gt(self, b: Self) -> Self {
            Avx(unsafe { _mm256_cmp_pd::<_CMP_GT_OQ>(self.0, b.0) })
        }
        #[inline(always)]
        fn eq(self, b: Self) -> Self {
            Avx(unsafe { _mm256_cmp_pd::<_CMP_EQ_OQ>(self.0, b.0) })
        }
        #[inline(always)]
        fn is_nan(self) -> Self {
            Avx(unsafe { _mm256_cmp_pd::<_CMP_UNORD_Q>(self.0, self.0) })
        }
        #[inline(always)]
        fn select(m: Self, a: Self, b: Self) -> Self {
            Avx(unsafe { _mm256_blendv_pd(b.0, a.0, m.0) })
        }
        #[inline(always)]
        fn or(self, b: Self) -> Self {
            Avx(unsafe { _mm256_or_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn pow2_neg_from_rounded(t: Self, round: Self) -> Self {
            unsafe {
                let k = _mm256_sub_epi64(_mm256_castpd_si256(t.0), _mm256_castpd_si256(round.0));
                let e = _mm256_sub_epi64(_mm256_set1_epi64x(1023), k);
                Avx(_mm256_castsi256_pd(_mm256_slli_epi64::<52>(e)))
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::Lane;
    use std::arch::x86_64::*;

    /// Eight lanes in one AVX-512 register. Only for code that runs after a
    /// successful AVX-512F check and is compiled with `target_feature =
    /// "avx512f"` (every method is inlined into such a caller). Masks are
    /// lane vectors (all ones / zero), as on the other types, so the lane
    /// code is the same; the compares' mask registers are widened to them.
    #[derive(Clone, Copy, Debug)]
    pub struct Avx512(__m512d);

    #[inline(always)]
    fn widen(k: __mmask8) -> Avx512 {
        // SAFETY: as for every method below
        Avx512(unsafe { _mm512_castsi512_pd(_mm512_maskz_set1_epi64(k, -1)) })
    }

    #[inline(always)]
    fn bits(x: __m512d) -> __m512i {
        // SAFETY: a bit cast
        unsafe { _mm512_castpd_si512(x) }
    }

    // SAFETY (every block below): an `Avx512` exists only inside functions
    // the operators call after `is_x86_feature_detected!("avx512f")`.
    impl Lane<8> for Avx512 {
        #[inline(always)]
        fn splat(x: f64) -> Self {
            Avx512(unsafe { _mm512_set1_pd(x) })
        }
        #[inline(always)]
        fn from_array(a: [f64; 8]) -> Self {
            Avx512(unsafe { _mm512_loadu_pd(a.as_ptr()) })
        }
        #[inline(always)]
        unsafe fn load(p: *const f64) -> Self {
            // SAFETY: the caller's
            Avx512(unsafe { _mm512_loadu_pd(p) })
        }
        #[inline(always)]
        unsafe fn gather(origin: *const f64, idx: *const u32) -> Self {
            // SAFETY: the caller's (offsets below 2^31, each address readable)
            Avx512(unsafe {
                let i = _mm256_loadu_si256(idx as *const __m256i);
                _mm512_i32gather_pd::<8>(i, origin)
            })
        }
        #[inline(always)]
        fn to_array(self) -> [f64; 8] {
            let mut a = [0.0; 8];
            unsafe { _mm512_storeu_pd(a.as_mut_ptr(), self.0) };
            a
        }
        #[inline(always)]
        fn add(self, b: Self) -> Self {
            Avx512(unsafe { _mm512_add_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn sub(self, b: Self) -> Self {
            Avx512(unsafe { _mm512_sub_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn mul(self, b: Self) -> Self {
            Avx512(unsafe { _mm512_mul_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn div(self, b: Self) -> Self {
            Avx512(unsafe { _mm512_div_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn neg(self) -> Self {
            let sign = bits(unsafe { _mm512_set1_pd(-0.0) });
            Avx512(unsafe { _mm512_castsi512_pd(_mm512_xor_si512(bits(self.0), sign)) })
        }
        #[inline(always)]
        fn abs(self) -> Self {
            Avx512(unsafe { _mm512_abs_pd(self.0) })
        }
        #[inline(always)]
        fn min(self, b: Self) -> Self {
            Avx512(unsafe { _mm512_min_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn max(self, b: Self) -> Self {
            // vmaxpd returns its second operand when either is NaN
            Avx512(unsafe { _mm512_max_pd(b.0, self.0) })
        }
        #[inline(always)]
        fn gt(self, b: Self) -> Self {
            widen(unsafe { _mm512_cmp_pd_mask::<_CMP_GT_OQ>(self.0, b.0) })
        }
        #[inline(always)]
        fn eq(self, b: Self) -> Self {
            widen(unsafe { _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(self.0, b.0) })
        }
        #[inline(always)]
        fn is_nan(self) -> Self {
            widen(unsafe { _mm512_cmp_pd_mask::<_CMP_UNORD_Q>(self.0, self.0) })
        }
        #[inline(always)]
        fn select(m: Self, a: Self, b: Self) -> Self {
            // a lane is chosen by its mask's top bit, as vblendvpd does
            unsafe {
                let k = sign_mask(bits(m.0));
                Avx512(_mm512_mask_blend_pd(k, b.0, a.0))
            }
        }
        #[inline(always)]
        fn or(self, b: Self) -> Self {
            Avx512(unsafe { _mm512_castsi512_pd(_mm512_or_si512(bits(self.0), bits(b.0))) })
        }
        #[inline(always)]
        fn pow2_neg_from_rounded(t: Self, round: Self) -> Self {
            unsafe {
                let k = _mm512_sub_epi64(bits(t.0), bits(round.0));
                let e = _mm512_sub_epi64(_mm512_set1_epi64(1023), k);
                Avx512(_mm512_castsi512_pd(_mm512_slli_epi64::<52>(e)))
            }
        }
    }

    /// The sign bits of eight 64-bit lanes as a mask (AVX-512F only: a
    /// signed compare with zero; `vpmovq2m` would need AVX-512DQ).
    #[inline(always)]
    unsafe fn sign_mask(x: __m512i) -> __mmask8 {
        // SAFETY: the caller's (AVX-512F)
        unsafe { _mm512_cmplt_epi64_mask(x, _mm512_setzero_si512()) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// load and gather read what plain indexing reads, on every lane type;
    /// the gather's origin may lie before the data (a block's base row).
    fn check<L: Lane<W>, const W: usize>() {
        let data: Vec<f64> = (0..64).map(|k| (k as f64).sqrt() - 3.0).collect();
        let idx: [u32; W] = std::array::from_fn(|k| [40, 17, 63, 17, 0, 5, 62, 33][k % 8]);
        // rows base.. of a field held from data[0]: row j at origin + j
        let base = 10u32;
        let rows = idx.map(|j| j + base);
        // SAFETY: data[10..10 + W] exists; origin + rows[k] = data + idx[k], in range
        let (l, g) = unsafe {
            let origin = data.as_ptr().wrapping_sub(base as usize);
            (
                L::load(data.as_ptr().add(10)),
                L::gather(origin, rows.as_ptr()),
            )
        };
        assert_eq!(l.to_array(), std::array::from_fn(|k| data[10 + k]));
        assert_eq!(g.to_array(), idx.map(|j| data[j as usize]));
    }

    /// Every operation of `L` on awkward operands (signed zeros, infinities,
    /// NaN, subnormals), as bits: a SIMD type must give the portable bits.
    fn ops<L: Lane<W>, const W: usize>(a: [f64; W], b: [f64; W]) -> Vec<u64> {
        let (x, y) = (L::from_array(a), L::from_array(b));
        let m = x.gt(y);
        let round = 1.5 * 2f64.powi(52);
        let t = L::from_array(std::array::from_fn(|k| round + (k as f64) - 3.0));
        let results = [
            x.add(y),
            x.sub(y),
            x.mul(y),
            x.div(y),
            x.neg(),
            x.abs(),
            // min for non-NaN operands, max with a non-NaN self (their contracts)
            L::select(
                x.is_nan().or(y.is_nan()),
                L::splat(0.0),
                x.abs().min(y.abs()),
            ),
            L::splat(2.0).max(y),
            m,
            x.eq(y),
            x.is_nan(),
            L::select(m, x, y),
            L::select(x.eq(y).or(x.is_nan()), y, x),
            L::pow2_neg_from_rounded(t, L::splat(round)),
        ];
        results
            .iter()
            .flat_map(|r| r.to_array().map(f64::to_bits))
            .collect()
    }

    fn operands<const W: usize>(seed: usize) -> ([f64; W], [f64; W]) {
        let pool = [
            0.0,
            -0.0,
            1.5,
            -2.25,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            5e-324,
            1e300,
            3.0,
        ];
        (
            std::array::from_fn(|k| pool[(seed + 3 * k) % pool.len()]),
            std::array::from_fn(|k| pool[(seed * 7 + k) % pool.len()]),
        )
    }

    #[test]
    fn load_and_gather_read_the_plain_values() {
        check::<Portable<4>, 4>();
        check::<Portable<8>, 8>();
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            #[target_feature(enable = "avx2")]
            unsafe fn avx() {
                check::<Avx, 4>();
            }
            // SAFETY: AVX2 checked above
            unsafe { avx() };
        }
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx512f") {
            #[target_feature(enable = "avx512f")]
            unsafe fn avx512() {
                check::<Avx512, 8>();
            }
            // SAFETY: AVX-512F checked above
            unsafe { avx512() };
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn simd_lanes_give_the_portable_bits_on_awkward_operands() {
        #[target_feature(enable = "avx2")]
        unsafe fn avx(a: [f64; 4], b: [f64; 4]) -> Vec<u64> {
            ops::<Avx, 4>(a, b)
        }
        #[target_feature(enable = "avx512f")]
        unsafe fn avx512(a: [f64; 8], b: [f64; 8]) -> Vec<u64> {
            ops::<Avx512, 8>(a, b)
        }
        for seed in 0..40 {
            if std::is_x86_feature_detected!("avx2") {
                let (a, b) = operands::<4>(seed);
                // SAFETY: AVX2 checked above
                assert_eq!(
                    unsafe { avx(a, b) },
                    ops::<Portable<4>, 4>(a, b),
                    "{a:?} {b:?}"
                );
            }
            if std::is_x86_feature_detected!("avx512f") {
                let (a, b) = operands::<8>(seed);
                // SAFETY: AVX-512F checked above
                assert_eq!(
                    unsafe { avx512(a, b) },
                    ops::<Portable<8>, 8>(a, b),
                    "{a:?} {b:?}"
                );
            }
        }
    }
}
