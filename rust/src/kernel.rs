//! Smoothing kernels W(d, h) with compact support 2h, in 1, 2 and 3 dimensions.
//!
//! Each kernel is a radial profile f(q), q = d / h, times a normalisation
//! sigma_D / h^D that makes the integral over the support equal to one:
//!
//! * `RevisedGaussian`, equation (5) of the seed paper:
//!   f = exp(-q^2) - exp(-4) for q <= 2. In 2D sigma = 1 / (pi (1 - 5 e^-4))
//!   = 1.10081 / pi, the paper's constant. Its first derivative does not vanish
//!   at q = 2, so W' jumps at the support edge (results for points lying exactly
//!   on d = 2h depend on round-off).
//! * `CubicSpline` (Monaghan & Lattanzio 1985): C2, support 2h.
//! * `WendlandC2` (Wendland 1995): C2, positive definite, support 2h; the 1D
//!   form is psi_{3,1}, the 2D/3D form psi_{3,1} of the higher dimension.
//!
//! Derivatives are taken with respect to the offset `s = x_j - x_i` (in units
//! of h when `h = 1`). The Hessian of a radial function is
//! `H = g I + d n n^T` with `g = f'/q`, `d = f'' - f'/q` and `n = s/|s|`;
//! [`Kernel::profile`] returns (f, g, d) in closed form, so neither g nor d is
//! a 0/0 at the origin (d -> 0 there for all three kernels).

use crate::error::{CoreError, Result};
use crate::lane::Lane;

/// erf(2), needed by the revised Gaussian's 1D and 3D normalisations.
const ERF_2: f64 = 0.995_322_265_018_952_7;

/// e^-4, the revised Gaussian's offset.
const E_MINUS_4: f64 = 0.018_315_638_888_734_18;

const LOG2_E: f64 = std::f64::consts::LOG2_E;
const LN2_HI: f64 = 6.931_471_803_691_238e-1;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
/// 1.5 * 2^52: adding it rounds to the nearest integer
const ROUND: f64 = 6_755_399_441_055_744.0;

/// e^-x for 0 <= x <= 700, inline and branch-free (the hot loop of the
/// moment assembly calls it once per pair): Cody-Waite reduction
/// x = k ln2 + r, |r| <= ln2 / 2, then a degree-13 Taylor polynomial of e^-r
/// (truncation < 2e-17 relative). Within 2 ulp of `f64::exp` (tested).
#[inline(always)]
pub fn exp_neg(x: f64) -> f64 {
    let t = x * LOG2_E + ROUND; // = ROUND + k exactly, k an integer: its bits are those of ROUND plus k
    let k = t - ROUND;
    let r = -((x - k * LN2_HI) - k * LN2_LO); // e^-x = 2^-k e^r, |r| <= 0.35
                                              // Estrin-style evaluation of sum r^n / n!, n = 0..13
    let r2 = r * r;
    let r4 = r2 * r2;
    let p01 = 1.0 + r;
    let p23 = 1.0 / 2.0 + r * (1.0 / 6.0);
    let p45 = 1.0 / 24.0 + r * (1.0 / 120.0);
    let p67 = 1.0 / 720.0 + r * (1.0 / 5040.0);
    let p89 = 1.0 / 40320.0 + r * (1.0 / 362880.0);
    let p1011 = 1.0 / 3628800.0 + r * (1.0 / 39916800.0);
    let p1213 = 1.0 / 479001600.0 + r * (1.0 / 6227020800.0);
    let p03 = p01 + r2 * p23;
    let p47 = p45 + r2 * p67;
    let p811 = p89 + r2 * p1011;
    let p = (p03 + r4 * p47) + (r4 * r4) * (p811 + r4 * p1213);
    // 2^-k from k's integer value read off t's bits (not `k as i64`, which
    // has no packed AVX2 form: [`exp_neg_lanes`] does the same in lanes)
    let k_int = (t.to_bits() as i64) - (ROUND.to_bits() as i64);
    let scale = f64::from_bits(((1023 - k_int) as u64) << 52);
    p * scale
}

/// [`exp_neg`] on `W` lanes: the same operations, so the same bits per lane.
#[inline(always)]
pub fn exp_neg_lanes<L: Lane<W>, const W: usize>(x: L) -> L {
    #[inline(always)]
    fn c<L: Lane<W>, const W: usize>(x: f64) -> L {
        L::splat(x)
    }
    let t = x.mul(c(LOG2_E)).add(c(ROUND));
    let k = t.sub(c(ROUND));
    let r = x.sub(k.mul(c(LN2_HI))).sub(k.mul(c(LN2_LO))).neg();
    let r2 = r.mul(r);
    let r4 = r2.mul(r2);
    #[inline(always)]
    fn pair<L: Lane<W>, const W: usize>(r: L, a: f64, b: f64) -> L {
        L::splat(a).add(r.mul(L::splat(b)))
    }
    let p01 = c::<L, W>(1.0).add(r);
    let p23 = pair(r, 1.0 / 2.0, 1.0 / 6.0);
    let p45 = pair(r, 1.0 / 24.0, 1.0 / 120.0);
    let p67 = pair(r, 1.0 / 720.0, 1.0 / 5040.0);
    let p89 = pair(r, 1.0 / 40320.0, 1.0 / 362880.0);
    let p1011 = pair(r, 1.0 / 3628800.0, 1.0 / 39916800.0);
    let p1213 = pair(r, 1.0 / 479001600.0, 1.0 / 6227020800.0);
    let p03 = p01.add(r2.mul(p23));
    let p47 = p45.add(r2.mul(p67));
    let p811 = p89.add(r2.mul(p1011));
    let p = p03
        .add(r4.mul(p47))
        .add(r4.mul(r4).mul(p811.add(r4.mul(p1213))));
    p.mul(L::pow2_neg_from_rounded(t, L::splat(ROUND)))
}

/// The radius of every kernel's support, in units of h.
pub const SUPPORT: f64 = 2.0;

/// Which kernel profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KernelKind {
    RevisedGaussian,
    CubicSpline,
    WendlandC2,
}

impl KernelKind {
    /// Parse the Python-facing name.
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "revised_gaussian" => Ok(Self::RevisedGaussian),
            "cubic_spline" => Ok(Self::CubicSpline),
            "wendland_c2" => Ok(Self::WendlandC2),
            other => Err(CoreError::input(
                "kernel",
                format!(
                    "unknown kernel {other:?}; expected one of \"revised_gaussian\", \
                     \"cubic_spline\", \"wendland_c2\""
                ),
            )),
        }
    }

    /// The Python-facing name.
    pub fn name(self) -> &'static str {
        match self {
            Self::RevisedGaussian => "revised_gaussian",
            Self::CubicSpline => "cubic_spline",
            Self::WendlandC2 => "wendland_c2",
        }
    }
}

/// A kernel of a given kind in a given dimension (1, 2 or 3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kernel {
    pub kind: KernelKind,
    pub dim: usize,
    /// sigma_D: W(d, h) = sigma / h^D * f(d / h).
    sigma: f64,
}

impl Kernel {
    /// A kernel for dimension `dim` in 1..=3.
    pub fn new(kind: KernelKind, dim: usize) -> Result<Self> {
        use std::f64::consts::PI;
        let e4 = (-4.0f64).exp();
        let integral = match (kind, dim) {
            // integral of f over the support, in units h = 1
            (KernelKind::RevisedGaussian, 1) => PI.sqrt() * ERF_2 - 4.0 * e4,
            (KernelKind::RevisedGaussian, 2) => PI * (1.0 - 5.0 * e4),
            (KernelKind::RevisedGaussian, 3) => PI.powf(1.5) * ERF_2 - 44.0 / 3.0 * PI * e4,
            (KernelKind::CubicSpline, 1) => 1.5,
            (KernelKind::CubicSpline, 2) => 0.7 * PI,
            (KernelKind::CubicSpline, 3) => PI,
            (KernelKind::WendlandC2, 1) => 1.6,
            (KernelKind::WendlandC2, 2) => 4.0 * PI / 7.0,
            (KernelKind::WendlandC2, 3) => 16.0 * PI / 21.0,
            (_, d) => {
                return Err(CoreError::input(
                    "points",
                    format!("dimension must be 1, 2 or 3, got {d}"),
                ))
            }
        };
        Ok(Self {
            kind,
            dim,
            sigma: 1.0 / integral,
        })
    }

    /// The normalisation sigma_D (W = sigma / h^D f(q)).
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// Radial profile at q = d/h >= 0: (f, g = f'/q, d = f'' - f'/q), all zero for q > 2.
    /// Unnormalised (multiply by sigma / h^D, and by h^-1 / h^-2 per derivative).
    #[inline]
    pub fn profile(&self, q: f64) -> (f64, f64, f64) {
        if q > SUPPORT {
            return (0.0, 0.0, 0.0);
        }
        match self.kind {
            KernelKind::RevisedGaussian => {
                let e = (-q * q).exp();
                (e - (-4.0f64).exp(), -2.0 * e, 4.0 * q * q * e)
            }
            KernelKind::CubicSpline => {
                if q < 1.0 {
                    (
                        1.0 - 1.5 * q * q + 0.75 * q * q * q,
                        -3.0 + 2.25 * q,
                        2.25 * q,
                    )
                } else {
                    let t = 2.0 - q;
                    let g = -0.75 * t * t / q;
                    (0.25 * t * t * t, g, 1.5 * t - g)
                }
            }
            KernelKind::WendlandC2 => {
                let t = 1.0 - 0.5 * q;
                if self.dim == 1 {
                    (t * t * t * (1.5 * q + 1.0), -3.0 * t * t, 3.0 * q * t)
                } else {
                    let t2 = t * t;
                    (t2 * t2 * (2.0 * q + 1.0), -5.0 * t2 * t, 7.5 * q * t2)
                }
            }
        }
    }

    /// The same profile from q^2 in the form the moment systems use:
    /// (f, g = f'/q, c = (f'' - f'/q) / q^2), so that the Hessian of f is
    /// `g I + c s s^T`. No square root for the revised Gaussian; c is set to 0
    /// at q = 0, where it multiplies s s^T = 0 (cubic spline and Wendland have
    /// c ~ 1/q there).
    #[inline(always)]
    pub fn radial_q2(&self, q2: f64) -> (f64, f64, f64) {
        if q2 > SUPPORT * SUPPORT {
            return (0.0, 0.0, 0.0);
        }
        match self.kind {
            KernelKind::RevisedGaussian => {
                let e = exp_neg(q2);
                (e - E_MINUS_4, -2.0 * e, 4.0 * e)
            }
            _ => {
                let q = q2.sqrt();
                let (f, g, d) = self.profile(q);
                (f, g, if q2 > 0.0 { d / q2 } else { 0.0 })
            }
        }
    }

    /// [`Kernel::radial_q2`] of `W` squared distances (the same bits per
    /// lane), as lane vectors (f, g, c), for [`crate::moments::lanes`].
    #[inline(always)]
    pub fn radial_q2_lanes<L: Lane<W>, const W: usize>(&self, q2: L) -> (L, L, L) {
        match self.kind {
            KernelKind::RevisedGaussian => {
                let support = L::splat(SUPPORT * SUPPORT);
                let e = exp_neg_lanes(q2.min(support));
                let outside = q2.gt(support);
                let zero = L::splat(0.0);
                (
                    L::select(outside, zero, e.sub(L::splat(E_MINUS_4))),
                    L::select(outside, zero, L::splat(-2.0).mul(e)),
                    L::select(outside, zero, L::splat(4.0).mul(e)),
                )
            }
            _ => {
                let x = q2.to_array();
                let (mut f, mut g, mut c) = ([0.0; W], [0.0; W], [0.0; W]);
                for l in 0..W {
                    (f[l], g[l], c[l]) = self.radial_q2(x[l]);
                }
                (L::from_array(f), L::from_array(g), L::from_array(c))
            }
        }
    }

    /// Normalised value W(|s|, h) for an offset `s` (physical units).
    pub fn value(&self, s: &[f64], h: f64) -> f64 {
        let q = norm(s) / h;
        self.sigma / h.powi(self.dim as i32) * self.profile(q).0
    }

    /// Normalised gradient dW/ds (physical units), written into `out`.
    pub fn gradient(&self, s: &[f64], h: f64, out: &mut [f64]) {
        let q = norm(s) / h;
        let (_, g, _) = self.profile(q);
        let c = self.sigma / h.powi(self.dim as i32 + 2) * g;
        for (o, si) in out.iter_mut().zip(s) {
            *o = c * si;
        }
    }

    /// Normalised Hessian d2W/ds_a ds_b (physical units), row-major D x D into `out`.
    pub fn hessian(&self, s: &[f64], h: f64, out: &mut [f64]) {
        let dim = self.dim;
        let r = norm(s);
        let q = r / h;
        let (_, g, d) = self.profile(q);
        let c = self.sigma / h.powi(dim as i32 + 2);
        for a in 0..dim {
            for b in 0..dim {
                let nn = if r > 0.0 { s[a] * s[b] / (r * r) } else { 0.0 };
                let delta = if a == b { 1.0 } else { 0.0 };
                out[a * dim + b] = c * (g * delta + d * nn);
            }
        }
    }
}

/// Euclidean norm.
#[inline]
pub fn norm(s: &[f64]) -> f64 {
    s.iter().map(|x| x * x).sum::<f64>().sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    const KINDS: [KernelKind; 3] = [
        KernelKind::RevisedGaussian,
        KernelKind::CubicSpline,
        KernelKind::WendlandC2,
    ];

    #[test]
    fn fast_exp_within_two_ulp() {
        let mut worst = 0.0f64;
        for i in 0..=400_000 {
            let x = i as f64 * 1e-5 * (1.0 + 1e-7 * (i % 7) as f64);
            let (a, b) = (exp_neg(x), (-x).exp());
            worst = worst.max((a - b).abs() / b);
        }
        assert!(worst < 2.0 * f64::EPSILON, "{worst:e}");
        assert_eq!(E_MINUS_4, (-4.0f64).exp());
        assert!((exp_neg(700.0) / (-700.0f64).exp() - 1.0).abs() < 1e-14);
    }

    #[test]
    fn paper_constant_in_2d() {
        let k = Kernel::new(KernelKind::RevisedGaussian, 2).unwrap();
        // equation (5): W = 1.10081 / (pi h^2) (...)
        assert!((k.sigma() * std::f64::consts::PI - 1.10081).abs() < 1e-5);
    }

    #[test]
    fn exactly_zero_outside_support() {
        for kind in KINDS {
            for dim in 1..=3 {
                let k = Kernel::new(kind, dim).unwrap();
                for q in [2.0 + 1e-12, 2.5, 10.0, 1e300] {
                    assert_eq!(k.profile(q), (0.0, 0.0, 0.0));
                }
            }
        }
    }

    #[test]
    fn profile_derivatives_match_finite_differences() {
        for kind in KINDS {
            for dim in 1..=3 {
                let k = Kernel::new(kind, dim).unwrap();
                for &q in &[0.05, 0.3, 0.7, 0.99, 1.01, 1.4, 1.9] {
                    let eps = 1e-5;
                    let f = |x: f64| k.profile(x).0;
                    let d1 = (f(q + eps) - f(q - eps)) / (2.0 * eps);
                    let d2 = (f(q + eps) - 2.0 * f(q) + f(q - eps)) / (eps * eps);
                    let (_, g, d) = k.profile(q);
                    assert!((g * q - d1).abs() < 1e-7, "{kind:?} {dim} q={q}");
                    assert!((d + g - d2).abs() < 1e-4, "{kind:?} {dim} q={q}");
                }
            }
        }
    }
}
