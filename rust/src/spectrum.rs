//! Spectrum estimates of an assembled operator (a stability check before
//! marching): rightmost real part, spectral radius, and the largest stable
//! forward-Euler step.
//!
//! Arnoldi (m = min(N, 120) steps, 60 above 2e5 free particles; full reorthogonalisation, a fixed seed) on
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
}

impl Restricted<'_> {
    fn apply(&self, x: &[f64], y: &mut [f64]) {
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

/// `a -= c b`, in parallel.
fn axpy_sub(a: &mut [f64], c: f64, b: &[f64]) {
    a.par_chunks_mut(BLOCK)
        .zip(b.par_chunks(BLOCK))
        .for_each(|(x, y)| x.iter_mut().zip(y).for_each(|(p, q)| *p -= c * q));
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
    let mut op = Restricted {
        nbrs,
        w,
        free,
        scale: 1.0,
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
        for _pass in 0..2 {
            for (j, vj) in basis.iter().enumerate() {
                let c = dot(&wv, vj);
                hess[(j, k)] += c;
                axpy_sub(&mut wv, c, vj);
            }
        }
        let beta = dot(&wv, &wv).sqrt();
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
