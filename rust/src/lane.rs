//! Four f64 lanes, one per particle, for [`crate::moments::lanes`]: the same IEEE
//! operations as scalar Rust on each lane (no fused multiply-add, no
//! reordering), so a lane's result has the bits of the one-particle code.
//!
//! Two implementations: [`Portable`] (plain arrays; what any CPU runs) and,
//! on x86_64, [`Avx`] (one 256-bit register). The compiler does not turn the
//! portable lane loops into 4-wide instructions by itself (it vectorises
//! across the dimensions instead), hence the explicit AVX type.

/// The operations the lane solve needs.
pub trait Lane: Copy {
    fn splat(x: f64) -> Self;
    fn from_array(a: [f64; 4]) -> Self;
    /// Four consecutive values from `p`.
    ///
    /// # Safety
    /// `p..p + 4` must be readable.
    unsafe fn load(p: *const f64) -> Self;
    /// `[*origin.add(idx[0]), ..., *origin.add(idx[3])]` (plain loads).
    ///
    /// # Safety
    /// `idx..idx + 4` must be readable, each `origin + idx[k]` a readable f64
    /// (the pointer arithmetic wraps: `origin` itself may lie outside the
    /// data), and every `idx[k] < 2^31` (the AVX gather takes signed 32-bit
    /// offsets).
    unsafe fn gather(origin: *const f64, idx: *const u32) -> Self;
    fn to_array(self) -> [f64; 4];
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

/// Four lanes as a plain array.
#[derive(Clone, Copy, Debug)]
pub struct Portable(pub [f64; 4]);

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

impl Lane for Portable {
    #[inline(always)]
    fn splat(x: f64) -> Self {
        Portable([x; 4])
    }
    #[inline(always)]
    fn from_array(a: [f64; 4]) -> Self {
        Portable(a)
    }
    #[inline(always)]
    unsafe fn load(p: *const f64) -> Self {
        // SAFETY: the caller's
        Portable(unsafe { std::ptr::read_unaligned(p as *const [f64; 4]) })
    }
    #[inline(always)]
    unsafe fn gather(origin: *const f64, idx: *const u32) -> Self {
        // SAFETY: the caller's
        unsafe {
            let i = std::ptr::read_unaligned(idx as *const [u32; 4]);
            Portable([
                *origin.wrapping_add(i[0] as usize),
                *origin.wrapping_add(i[1] as usize),
                *origin.wrapping_add(i[2] as usize),
                *origin.wrapping_add(i[3] as usize),
            ])
        }
    }
    #[inline(always)]
    fn to_array(self) -> [f64; 4] {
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

#[cfg(target_arch = "x86_64")]
pub use avx::Avx;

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
    impl Lane for Avx {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// load and gather read what plain indexing reads, on both lane types;
    /// the gather's origin may lie before the data (a block's base row).
    fn check<L: Lane>() {
        let data: Vec<f64> = (0..64).map(|k| (k as f64).sqrt() - 3.0).collect();
        let idx: [u32; 4] = [40, 17, 63, 17];
        // rows base.. of a field held from data[0]: row j at origin + j
        let base = 10u32;
        let rows = idx.map(|j| j + base);
        // SAFETY: data[10..14] exists; origin + rows[k] = data + idx[k], in range
        let (l, g) = unsafe {
            let origin = data.as_ptr().wrapping_sub(base as usize);
            (
                L::load(data.as_ptr().add(10)),
                L::gather(origin, rows.as_ptr()),
            )
        };
        assert_eq!(l.to_array(), [data[10], data[11], data[12], data[13]]);
        assert_eq!(g.to_array(), idx.map(|j| data[j as usize]));
    }

    #[test]
    fn load_and_gather_read_the_plain_values() {
        check::<Portable>();
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            #[target_feature(enable = "avx2")]
            unsafe fn avx() {
                check::<Avx>();
            }
            // SAFETY: AVX2 checked above
            unsafe { avx() };
        }
    }
}
