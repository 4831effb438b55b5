//! Spectrum estimates of an assembled operator (a stability check before
//! marching): rightmost real part, spectral radius, and the largest stable
//! forward-Euler step.
//!
//! Arnoldi (m = min(N, 120) steps, 60 above 2e5 free particles; classical
//! Gram-Schmidt twice, see [`orthogonalise`]; a fixed seed) on
//! the operator restricted to the free particles (Dirichlet ones removed)
//! gives Ritz values that converge first to the outermost eigenvalues: the
//! growing grid-scale modes of an unstable stencil and the most negative
//! eigenvalues. Two rigorous Gershgorin bounds complete it: the rightmost real
//! part is at most `max_i (w_ii + sum_{j != i} |w_ij|)` (0 for an M-matrix
//! stencil) and the spectral radius at most `max_i sum_j |w_ij|`. The
//! reported rightmost real part is the smaller of the Arnoldi estimate and
//! its bound; the stable step is `min over Ritz values of 2 |Re l| / |l|^2`.

use nalgebra::{DMatrix, Schur};
use rayon::prelude::*;

use crate::neighbours::NeighbourList;
use crate::sparse::{self, dot};

/// What [`estimate`] finds.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectrum {
    /// estimate of max Re(lambda), 1/s per unit diffusivity (1/m^2)
    pub max_real: f64,
    /// estimate of max |lambda|
    pub spectral_radius: f64,
    /// largest forward-Euler step with |1 + dt lambda| <= 1 for every Ritz value
    pub stable_dt: f64,
    /// Gershgorin bound on max Re(lambda)
    pub real_bound: f64,
    /// particles where the rightmost mode is largest (most first), when it grows
    pub mode_particles: Vec<usize>,
}

struct Restricted<'a> {
    nbrs: &'a NeighbourList,
    w: &'a [f64],
    free: &'a [bool],
    /// the operator is applied times this (1 / its Gershgorin radius), so
    /// that the Krylov vectors stay O(1) whatever the operator's units
    scale: f64,
    /// every weight of every free row is finite (then a column of a fixed
    /// particle, whose entry of every Krylov vector is zero, adds nothing
    /// and need not be tested)
    finite: bool,
}

impl Restricted<'_> {
    /// `y = scale A x` on the free rows, 0 on the others, for an `x` that is
    /// zero on the fixed particles (every Krylov vector is).
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        debug_assert!((0..x.len()).all(|i| self.free[i] || x[i] == 0.0));
        if self.finite {
            sparse::apply(self.nbrs, self.w, x, y);
            let (free, scale) = (self.free, self.scale);
            sparse::update(y, |i, v| if free[i] { v * scale } else { 0.0 });
            return;
        }
        let off = self.nbrs.offsets();
        let idx = self.nbrs.indices();
        y.par_chunks_mut(BLOCK).enumerate().for_each(|(c, out)| {
            for (k, yi) in out.iter_mut().enumerate() {
                let i = c * BLOCK + k;
                if !self.free[i] {
                    *yi = 0.0;
                    continue;
                }
                let mut s = 0.0;
                for k in off[i]..off[i + 1] {
                    let j = idx[k] as usize;
                    if self.free[j] {
                        s += self.w[k] * x[j];
                    }
                }
                *yi = s * self.scale;
            }
        });
    }
}

/// Entries per parallel block of the vector operations (the block of
/// [`sparse::dot`], so its sums are the same for any thread count).
const BLOCK: usize = sparse::BLOCK;

/// Entries per block of [`orthogonalise`]: fixed (its sums are added in
/// block order, so the same for any thread count), and small enough that a
/// block of the whole basis (120 vectors, 960 KiB) stays in cache from one
/// use to the next within a sweep.
const ORTH: usize = 1024;

/// Classical Gram-Schmidt, twice ("twice is enough": orthogonal to round-off
/// like the modified process run twice), of `w` against the orthonormal
/// `basis`: returns the coefficients (both passes summed) and the norm of
/// what is left in `w`. Three sweeps over the basis instead of modified
/// Gram-Schmidt's four (a dot product and an update per vector, per pass),
/// and each a block of `w` against every vector while it is in cache: the
/// first pass's dot products; its update fused with the second pass's dot
/// products; the second update fused with the norm. Over blocks of [`ORTH`]
/// entries in parallel, block sums added in block order.
fn orthogonalise(basis: &[Vec<f64>], w: &mut [f64]) -> (Vec<f64>, f64) {
    let parallel = w.len() > 4 * ORTH;
    // one sweep: `sweep(block c, h, dots)` on every block, the blocks'
    // results added in block order
    let blocks = |w: &mut [f64], h: &[f64], dots: bool| -> Vec<f64> {
        let one = |(c, wb): (usize, &mut [f64])| sweep(basis, c, wb, h, dots);
        let parts: Vec<Vec<f64>> = if parallel {
            w.par_chunks_mut(ORTH).enumerate().map(one).collect()
        } else {
            w.chunks_mut(ORTH).enumerate().map(one).collect()
        };
        let mut sum = vec![0.0; parts.first().map_or(0, Vec::len)];
        for p in &parts {
            for (s, x) in sum.iter_mut().zip(p) {
                *s += x;
            }
        }
        sum
    };
    let h1 = blocks(w, &[], true); // (no update in the first sweep)
    let h2 = blocks(w, &h1, true);
    let norm2 = blocks(w, &h2, false);
    let coeffs = h1.iter().zip(&h2).map(|(a, b)| a + b).collect();
    (coeffs, norm2.first().copied().unwrap_or(0.0).sqrt())
}

/// Block c of a sweep: `wb -= sum_j h_j v_j` (in basis order,
/// element-wise), then the dot products of `wb` with every vector (`dots`)
/// or its squared norm (one value). On the AVX2 path where the CPU has it:
/// the same operations in the same order, so the same bits.
fn sweep(basis: &[Vec<f64>], c: usize, wb: &mut [f64], h: &[f64], dots: bool) -> Vec<f64> {
    #[cfg(target_arch = "x86_64")]
    if crate::operators::wide_registers() {
        // SAFETY: the CPU has AVX2 (checked just above)
        return unsafe { sweep_avx2(basis, c, wb, h, dots) };
    }
    sweep_in(basis, c, wb, h, dots)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sweep_avx2(
    basis: &[Vec<f64>],
    c: usize,
    wb: &mut [f64],
    h: &[f64],
    dots: bool,
) -> Vec<f64> {
    sweep_in(basis, c, wb, h, dots)
}

#[inline(always)]
fn sweep_in(basis: &[Vec<f64>], c: usize, wb: &mut [f64], h: &[f64], dots: bool) -> Vec<f64> {
    let lo = c * ORTH;
    let hi = lo + wb.len();
    for (v, hj) in basis.iter().zip(h) {
        for (x, y) in wb.iter_mut().zip(&v[lo..hi]) {
            *x -= hj * y;
        }
    }
    if dots {
        basis
            .iter()
            .map(|v| sparse::dot_serial(&v[lo..hi], wb))
            .collect()
    } else {
        vec![sparse::dot_serial(wb, wb)]
    }
}

/// Gershgorin bounds of `w` (over `nbrs`) restricted to `free` particles:
/// (`max_i w_ii + sum_{j != i} |w_ij|`, an upper bound on every eigenvalue's
/// real part; `max_i |w_ii| + sum_{j != i} |w_ij|`, on the spectral radius),
/// over free rows and columns. O(nnz), no iteration: enough to prove that an
/// M-matrix stencil has no growing mode (its first bound is 0 up to round-off).
/// (-inf, 0) when no particle is free.
pub fn gershgorin(nbrs: &NeighbourList, w: &[f64], free: &[bool]) -> (f64, f64) {
    let (mut real_bound, mut radius_bound) = (f64::NEG_INFINITY, 0.0f64);
    for i in (0..nbrs.len()).filter(|&i| free[i]) {
        let (mut diag, mut off_sum) = (0.0, 0.0);
        for k in nbrs.offsets()[i]..nbrs.offsets()[i + 1] {
            let j = nbrs.indices()[k] as usize;
            if j == i {
                diag += w[k];
            } else if free[j] {
                off_sum += w[k].abs();
            }
        }
        real_bound = real_bound.max(diag + off_sum);
        radius_bound = radius_bound.max(diag.abs() + off_sum);
    }
    (real_bound, radius_bound)
}

/// Estimate the spectrum of `w` (over `nbrs`) restricted to `free` particles.
pub fn estimate(nbrs: &NeighbourList, w: &[f64], free: &[bool]) -> Spectrum {
    let n = nbrs.len();
    let off = nbrs.offsets();
    let finite = (0..n)
        .filter(|&i| free[i])
        .all(|i| w[off[i]..off[i + 1]].iter().all(|x| x.is_finite()));
    let mut op = Restricted {
        nbrs,
        w,
        free,
        scale: 1.0,
        finite,
    };
    let n_free = free.iter().filter(|&&f| f).count();
    let (real_bound, radius_bound) = gershgorin(nbrs, w, free);
    if n_free == 0 {
        return Spectrum {
            max_real: 0.0,
            spectral_radius: 0.0,
            stable_dt: f64::INFINITY,
            real_bound: 0.0,
            mode_particles: vec![],
        };
    }
    if !(radius_bound.is_finite() && real_bound.is_finite()) {
        // weights that overflow: no estimate (the caller refuses the operator)
        return Spectrum {
            max_real: f64::NAN,
            spectral_radius: f64::INFINITY,
            stable_dt: 0.0,
            real_bound,
            mode_particles: vec![],
        };
    }
    let sigma = if radius_bound > 0.0 {
        radius_bound
    } else {
        1.0
    };
    op.scale = 1.0 / sigma;
    // 120 Krylov vectors (60 above 2e5 free particles: the basis is m N
    // doubles, and its reorthogonalisation streams it 4 m times)
    let m = n_free.min(if n_free > 200_000 { 60 } else { 120 });
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut v0: Vec<f64> = (0..n)
        .map(|i| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            if free[i] {
                (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            } else {
                0.0
            }
        })
        .collect();
    let norm = dot(&v0, &v0).sqrt();
    v0.iter_mut().for_each(|x| *x /= norm);
    let mut basis = vec![v0];
    let mut hess = DMatrix::<f64>::zeros(m + 1, m);
    let mut k_used = m;
    for k in 0..m {
        let mut wv = vec![0.0; n];
        op.apply(&basis[k], &mut wv);
        let (coeffs, beta) = orthogonalise(&basis, &mut wv);
        for (j, c) in coeffs.iter().enumerate() {
            hess[(j, k)] = *c;
        }
        hess[(k + 1, k)] = beta;
        if beta <= 1e-12 * (radius_bound / sigma).max(1e-300) || !beta.is_finite() {
            k_used = k + 1;
            break;
        }
        wv.iter_mut().for_each(|x| *x /= beta);
        basis.push(wv);
    }
    let h = hess.view((0, 0), (k_used, k_used)).into_owned();
    // Ritz values of the scaled operator, back in the operator's units. The
    // QR iteration is capped (nalgebra's uncapped one never returned on some
    // finite Hessenberg matrices, e.g. a thermal cloud of mostly isolated
    // particles, and stalls on a non-finite one): without convergence, the
    // Gershgorin bounds stand in (conservative: a positive real bound is
    // reported as a possible growing mode).
    let schur = if h.iter().all(|x| x.is_finite()) {
        Schur::try_new(h, f64::EPSILON, 200 * k_used.max(1))
    } else {
        None
    };
    let ritz: Vec<nalgebra::Complex<f64>> = match schur {
        Some(s) => s.complex_eigenvalues().iter().map(|l| l * sigma).collect(),
        None => vec![
            nalgebra::Complex::new(real_bound, 0.0),
            nalgebra::Complex::new(-radius_bound, 0.0),
        ],
    };
    let mut max_real = f64::NEG_INFINITY;
    let mut radius = 0.0f64;
    let mut stable_dt = f64::INFINITY;
    for l in ritz.iter() {
        max_real = max_real.max(l.re);
        radius = radius.max(l.norm());
        // neutral or growing Ritz values (the constant mode of a free
        // operator, round-off) do not bound the step; growth is reported by
        // max_real
        if l.re < -1e-12 * radius_bound {
            stable_dt = stable_dt.min(-2.0 * l.re / l.norm_sqr());
        }
    }
    let max_real = max_real.min(real_bound);
    let mut mode_particles = Vec::new();
    if max_real > 1e-9 * radius.max(1e-300) {
        // power iteration on (A + rho I): its dominant vector is the growing mode
        let shift = radius_bound / sigma;
        let mut x = basis[0].clone();
        let mut y = vec![0.0; n];
        for _ in 0..300 {
            op.apply(&x, &mut y);
            for i in 0..n {
                y[i] += shift * x[i] * f64::from(u8::from(free[i]));
            }
            let nrm = dot(&y, &y).sqrt().max(1e-300);
            for i in 0..n {
                x[i] = y[i] / nrm;
            }
        }
        let mut order: Vec<usize> = (0..n).filter(|&i| free[i]).collect();
        order.sort_by(|&a, &b| x[b].abs().total_cmp(&x[a].abs()));
        mode_particles = order.into_iter().take(8).collect();
    }
    Spectrum {
        max_real,
        spectral_radius: radius,
        stable_dt,
        real_bound,
        mode_particles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vector(n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .collect()
    }

    /// An orthonormal basis of `m` vectors (modified Gram-Schmidt, twice).
    fn basis(n: usize, m: usize) -> Vec<Vec<f64>> {
        let mut out: Vec<Vec<f64>> = Vec::new();
        for k in 0..m {
            let mut v = vector(n, 11 + k as u64);
            for _ in 0..2 {
                for b in &out {
                    let c: f64 = v.iter().zip(b).map(|(x, y)| x * y).sum();
                    v.iter_mut().zip(b).for_each(|(x, y)| *x -= c * y);
                }
            }
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            v.iter_mut().for_each(|x| *x /= norm);
            out.push(v);
        }
        out
    }

    /// Classical Gram-Schmidt twice leaves `w` orthogonal to the basis to
    /// round-off, with `w = V c + rest` and `|rest|` its reported norm; the
    /// same bits on 1, 2 and 3 threads (a vector of several blocks).
    #[test]
    fn orthogonalise_is_exact_to_round_off_and_the_same_for_any_thread_count() {
        for (n, m) in [(10, 3), (1681, 40), (9 * ORTH + 17, 25)] {
            let v = basis(n, m);
            let w0 = vector(n, 5);
            let runs: Vec<(Vec<f64>, Vec<f64>, f64)> = [1, 2, 3]
                .iter()
                .map(|&t| {
                    let mut w = w0.clone();
                    let (c, beta) = sparse::on_threads(t, || orthogonalise(&v, &mut w));
                    (w, c, beta)
                })
                .collect();
            let bits = |x: &[f64]| x.iter().map(|y| y.to_bits()).collect::<Vec<_>>();
            for r in &runs[1..] {
                assert_eq!(bits(&r.0), bits(&runs[0].0), "n = {n}");
                assert_eq!(bits(&r.1), bits(&runs[0].1));
                assert_eq!(r.2.to_bits(), runs[0].2.to_bits());
            }
            let (w, c, beta) = &runs[0];
            for b in &v {
                let d: f64 = w.iter().zip(b).map(|(x, y)| x * y).sum();
                assert!(
                    d.abs() <= 1e-14 * beta.max(1.0),
                    "n = {n}: residual . basis = {d:e}"
                );
            }
            let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!((norm - beta).abs() <= 1e-13 * norm);
            for i in 0..n {
                let back: f64 = w[i] + v.iter().zip(c).map(|(b, cj)| cj * b[i]).sum::<f64>();
                assert!((back - w0[i]).abs() <= 1e-13, "n = {n}, entry {i}");
            }
        }
    }

    /// A non-finite weight from a free row to a fixed particle is outside the
    /// restricted operator: the estimate is that of the same weights with it
    /// zeroed, to round-off (the mat-vec then takes its per-neighbour path,
    /// which sums each row in one running sum, not four).
    #[test]
    fn a_non_finite_weight_to_a_fixed_column_is_ignored() {
        let side = 12;
        let pts: Vec<[f64; 2]> = (0..side * side)
            .map(|k| [(k % side) as f64, (k / side) as f64])
            .collect();
        let nbrs = NeighbourList::build(&pts, &vec![1.5; pts.len()]).unwrap();
        let free: Vec<bool> = (0..pts.len())
            .map(|k| k % side != 0 && k / side != 0)
            .collect();
        // a 9-point Laplacian: -1 to each neighbour, the diagonal closing the row
        let (off, idx) = (nbrs.offsets(), nbrs.indices());
        let mut w = vec![0.0; nbrs.nnz()];
        for i in 0..pts.len() {
            let mut diag = 0.0;
            for k in off[i]..off[i + 1] {
                if idx[k] as usize != i {
                    w[k] = 1.0;
                    diag -= 1.0;
                }
            }
            let own = (off[i]..off[i + 1])
                .find(|&k| idx[k] as usize == i)
                .unwrap();
            w[own] = diag;
        }
        let clean = estimate(&nbrs, &w, &free);
        // row 13 (free) reaches particle 0 (fixed)
        let k = (off[13]..off[14]).find(|&k| idx[k] == 0).unwrap();
        let mut dirty = w.clone();
        dirty[k] = f64::INFINITY;
        let mut zeroed = w.clone();
        zeroed[k] = 0.0;
        let (a, b) = (
            estimate(&nbrs, &dirty, &free),
            estimate(&nbrs, &zeroed, &free),
        );
        // eigenvalues to round-off of the spectral radius, the step to 1e-12
        let rho = b.spectral_radius;
        assert!(
            (a.max_real - b.max_real).abs() <= 1e-12 * rho,
            "{a:?} {b:?}"
        );
        assert!((a.spectral_radius - rho).abs() <= 1e-12 * rho);
        assert!((a.stable_dt - b.stable_dt).abs() <= 1e-12 * b.stable_dt);
        assert_eq!(a.real_bound, b.real_bound);
        // a finite weight to a fixed particle changes nothing (fast path both)
        assert_eq!(clean, b);
        assert!(a.max_real < 0.0 && a.stable_dt > 0.0, "{a:?}");
    }

    /// The AVX2 sweep has the bits of the portable one.
    #[test]
    fn both_sweeps_give_the_same_bits() {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            let v = basis(3 * ORTH, 30);
            let h: Vec<f64> = vector(30, 3);
            for (c, dots) in [(0, true), (2, false), (1, true)] {
                let mut a = vector(ORTH, 9 + c as u64);
                let mut b = a.clone();
                let ra = sweep_in(&v, c, &mut a, &h, dots);
                // SAFETY: the CPU has AVX2 (checked above)
                let rb = unsafe { sweep_avx2(&v, c, &mut b, &h, dots) };
                assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
                assert!(ra.iter().zip(&rb).all(|(x, y)| x.to_bits() == y.to_bits()));
            }
        } else {
            eprintln!("no AVX2 on this CPU: the AVX2 sweep is not run");
        }
    }
}
