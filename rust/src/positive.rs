//! The stable Laplacian: stencils constrained to be M-matrices.
//!
//! For particle i the weights `w_ij >= 0` (j != i) are the regularised
//! non-negative least-squares solution of the moment conditions that make
//! `L T_i = sum_j w_ij (T_j - T_i)` exact for every quadratic:
//!
//! ```text
//!   sum_j w_ij (x_j - x_i)            = b1      (0 planar; (1/r_i, 0) axisymmetric)
//!   sum_j w_ij (x_j - x_i)(x_j - x_i)^T = 2 I   (axis, r = 0: diag(4, 2))
//! ```
//!
//! plus a small penalty `1e-11 sum_j (w_ij / W_ij)^2` that spreads weight onto
//! near neighbours. Off-diagonals are >= 0 and rows sum to zero, so every
//! Gershgorin disc lies in Re(lambda) <= 0: the operator has no growing mode
//! for any h/dx or cloud, and forward Euler is stable for dt <= 1 / max_i |w_ii|.
//! Where the moment conditions are feasible (interior of lattices, jittered and
//! random clouds) the stencil is exact for quadratics: second order on
//! lattices. Where they are not (one-sided free boundaries) the least-squares
//! point is taken: still stable, first order, close to zero normal flux.
//!
//! The axisymmetric geometry mirrors the cloud across the axis: particle j at
//! (r_j, z_j) also stands as a ghost at (-r_j, z_j), whose weight folds back
//! onto j (T is even in r). This makes axis neighbourhoods symmetric, which is
//! what cures the direct form's positive axis eigenvalues.

use std::cell::RefCell;

use crate::kernel::Kernel;
use crate::moments::Neighbourhood;
use crate::nnls;
use crate::operators::{Geometry, AXIS_TOLERANCE};
use crate::scratch;

/// Regularisation weight (dimensionless).
const PENALTY: f64 = 1e-11;

/// Per-thread buffers of [`laplacian_weights`], reused from particle to
/// particle (no allocation per particle on the fast path).
#[derive(Default)]
struct Scratch {
    /// candidate columns: neighbour slot, and scaled offset (D per column)
    slots: Vec<usize>,
    offs: Vec<f64>,
    /// moment matrix (m x n, row-major), penalty, dual scaling
    a: Vec<f64>,
    reg: Vec<f64>,
    d: Vec<f64>,
    /// the dual Newton's weights, trial weights and active set
    newton: Newton,
}

/// Buffers of [`dual_newton`].
#[derive(Default)]
struct Newton {
    w: Vec<f64>,
    wt: Vec<f64>,
    active: Vec<bool>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// Write particle i's Laplacian weights (physical units, one per neighbour
/// slot, the diagonal at i's own slot). Returns the moment residual
/// (dimensionless; ~0 where the stencil is exact for quadratics).
pub fn laplacian_weights<const D: usize>(
    kernel: &Kernel,
    i: usize,
    nb: &Neighbourhood<'_, D>,
    geometry: Geometry,
    out: &mut [f64],
) -> f64 {
    scratch::with(&SCRATCH, |s| {
        weights_into::<D>(kernel, i, nb, geometry, out, s)
    })
}

fn weights_into<const D: usize>(
    kernel: &Kernel,
    i: usize,
    nb: &Neighbourhood<'_, D>,
    geometry: Geometry,
    out: &mut [f64],
    scratch: &mut Scratch,
) -> f64 {
    let h = nb.h;
    let axi = geometry == Geometry::Axisymmetric && D == 2;
    let r_i = nb.xi[0];
    let on_axis = axi && r_i <= AXIS_TOLERANCE * h;
    let Scratch {
        slots,
        offs,
        a,
        reg,
        d,
        newton,
    } = scratch;
    slots.clear();
    offs.clear();
    let self_slot = for_each_fitted_offset(i, nb, axi, |slot, s| {
        slots.push(slot);
        offs.extend_from_slice(&s);
    })
    .unwrap_or(0);
    out.fill(0.0);
    let n = slots.len();
    if n == 0 {
        return f64::INFINITY;
    }
    // Length scale of the moment system: h, or the neighbourhood's own extent
    // where that is smaller (a cluster far tighter than h). The exactly
    // consistent stencil does not depend on this scale, but the conditioning
    // of the dual Newton and the penalty's weight against the moment residual
    // do: in h units a 1e-6 h cluster has moments of 1e-12 and the stencil
    // would be lost to the penalty. Floored at 1e-6 h, below which a
    // neighbourhood is degenerate and its weights (~ 1 / extent^2) would
    // overflow; there the regularised least-squares point is taken.
    let extent = offs
        .chunks_exact(D)
        .map(|s| s.iter().map(|x| x * x).sum::<f64>())
        .fold(0.0f64, f64::max)
        .sqrt();
    let shrink = extent.clamp(1e-6, 1.0);
    let ell = h * shrink;
    if shrink < 1.0 {
        offs.iter_mut().for_each(|x| *x /= shrink);
    }
    let m = D + D * (D + 1) / 2;
    a.clear();
    a.resize(m * n, 0.0);
    reg.clear();
    reg.resize(n, 0.0);
    let w0 = kernel.radial_q2(0.0).0;
    for (c, s) in offs.chunks_exact(D).enumerate() {
        let mut row = 0;
        for a_ in 0..D {
            a[row * n + c] = s[a_];
            row += 1;
        }
        for p in 0..D {
            for q in p..D {
                a[(row) * n + c] = s[p] * s[q];
                row += 1;
            }
        }
        let q2: f64 = s.iter().map(|x| x * x).sum::<f64>() * shrink * shrink;
        let w = kernel.radial_q2(q2).0 / w0;
        reg[c] = PENALTY / (w + 1e-2).powi(2);
    }
    // right-hand sides (scaled by ell^2)
    let mut b = [0.0; 9];
    if axi && !on_axis {
        b[0] = ell / r_i;
    }
    let mut row = D;
    for p in 0..D {
        for q in p..D {
            if p == q {
                b[row] = if on_axis && p == 0 { 4.0 } else { 2.0 };
            }
            row += 1;
        }
    }
    let b = &b[..m];
    // fast path: the exactly consistent minimum-penalty stencil from its
    // m-dimensional dual (feasible neighbourhoods); otherwise the NNLS point
    d.clear();
    d.extend(reg.iter().map(|r| PENALTY / r));
    let fallback;
    let (w, residual): (&[f64], f64) = if dual_newton(a, m, n, b, d, newton) {
        (&newton.w, 0.0)
    } else {
        fallback = nnls::solve(a, m, n, b, reg);
        (&fallback.0, fallback.1)
    };
    let inv_ell2 = 1.0 / (ell * ell);
    let mut diag = 0.0;
    for (c, slot) in slots.iter().enumerate() {
        let wij = w[c] * inv_ell2;
        out[*slot] += wij;
        diag -= wij;
    }
    out[self_slot] += diag;
    let scale = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    residual / scale
}

/// Call `visit(slot, s)` for particle i's neighbours as scaled offsets
/// `s = (x_j - x_i) / h_i` with their neighbour slots, i itself and points
/// coincident with it left out; with `axi`, each neighbour j with r_j > 0
/// (i included) followed by its ghost at (-r_j, z_j) where that lies within
/// the support (|s| <= 2). Returns i's own slot (None if i is not among its
/// neighbours). The fits of this module and of [`crate::quartic`] take these
/// points (a callback, not an iterator: it inlines into the fits' loops).
#[inline(always)]
pub fn for_each_fitted_offset<const D: usize>(
    i: usize,
    nb: &Neighbourhood<'_, D>,
    axi: bool,
    mut visit: impl FnMut(usize, [f64; D]),
) -> Option<usize> {
    let h = nb.h;
    let mut self_slot = None;
    for (slot, &j) in nb.neighbours.iter().enumerate() {
        let xj = &nb.points[j as usize];
        let mut s = [0.0; D];
        for a in 0..D {
            s[a] = (xj[a] - nb.xi[a]) / h;
        }
        if j as usize == i {
            self_slot = Some(slot);
        } else if s.iter().any(|&x| x != 0.0) {
            visit(slot, s); // coincident points exchange nothing
        }
        if axi && xj[0] > 0.0 {
            let mut g = s;
            g[0] = (-xj[0] - nb.xi[0]) / h;
            if g.iter().map(|x| x * x).sum::<f64>() <= 4.0 {
                visit(slot, g);
            }
        }
    }
    self_slot
}

/// Solve `min sum_j w_j^2 / d_j  s.t.  A w = b, w >= 0` through its dual:
/// `w_j = d_j max(0, a_j . lambda)`, Newton on the m equations `A w(lambda) = b`
/// (semismooth: the Jacobian sums `d_j a_j a_j^T` over the active columns),
/// with a backtracking line search. `None` when it does not converge to a
/// relative residual of 1e-12 (an infeasible, one-sided neighbourhood).
/// The weights are left in `buf.w` when it returns true.
fn dual_newton(a: &[f64], m: usize, n: usize, b: &[f64], d: &[f64], buf: &mut Newton) -> bool {
    // the system's size as a constant, so its loops unroll (1D, 2D, 3D)
    match m {
        2 => dual_newton_m::<2>(a, n, b, d, buf),
        5 => dual_newton_m::<5>(a, n, b, d, buf),
        9 => dual_newton_m::<9>(a, n, b, d, buf),
        _ => None,
    }
    .is_some()
}

/// [`dual_newton`] for m = M moment conditions. Each accepted line-search
/// trial's weights and residual are the next iteration's (not recomputed).
fn dual_newton_m<const M: usize>(
    a: &[f64],
    n: usize,
    b: &[f64],
    d: &[f64],
    buf: &mut Newton,
) -> Option<()> {
    let bnorm = b.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-300);
    let col = |j: usize, r: usize| a[r * n + j];
    // w(lambda), written into a buffer reused by every iteration
    let weights = |lam: &[f64; M], w: &mut Vec<f64>| {
        w.clear();
        w.extend((0..n).map(|j| {
            let s: f64 = (0..M).map(|r| col(j, r) * lam[r]).sum();
            d[j] * s.max(0.0)
        }));
    };
    let residual = |w: &[f64]| -> [f64; M] {
        let mut f = [0.0; M];
        for r in 0..M {
            f[r] = a[r * n..(r + 1) * n]
                .iter()
                .zip(w)
                .map(|(x, y)| x * y)
                .sum::<f64>()
                - b[r];
        }
        f
    };
    let norm = |f: &[f64; M]| f.iter().map(|x| x * x).sum::<f64>().sqrt();
    // start from lambda = 0: w = 0, residual -b, and every column active
    // (the first Newton step is the unconstrained solution)
    let mut lam = [0.0; M];
    let Newton { w, wt, active } = buf;
    w.clear();
    w.resize(n, 0.0);
    active.clear();
    active.resize(n, true);
    let mut f = [0.0; M];
    f.iter_mut().zip(b).for_each(|(x, y)| *x = -y);
    let mut fn0 = norm(&f);
    for _ in 0..40 {
        if fn0 <= 1e-12 * bnorm {
            return Some(());
        }
        let mut jac = [[0.0; M]; M];
        for j in (0..n).filter(|&j| active[j]) {
            for p in 0..M {
                for q in 0..M {
                    jac[p][q] += d[j] * col(j, p) * col(j, q);
                }
            }
        }
        let step = solve_small::<M>(&jac, &f, M)?;
        let mut t = 1.0;
        loop {
            let mut trial = lam;
            for r in 0..M {
                trial[r] -= t * step[r];
            }
            weights(&trial, wt);
            let ft = residual(wt);
            let fnt = norm(&ft);
            if fnt < (1.0 - 1e-4 * t) * fn0 || t < 1e-6 {
                lam = trial;
                for j in 0..n {
                    active[j] = wt[j] > 0.0;
                }
                std::mem::swap(w, wt);
                (f, fn0) = (ft, fnt);
                break;
            }
            t *= 0.5;
        }
    }
    None
}

/// Gaussian elimination with partial pivoting on the leading m x m block.
fn solve_small<const M: usize>(jac: &[[f64; M]; M], f: &[f64; M], m: usize) -> Option<[f64; M]> {
    let mut a = *jac;
    let mut x = *f;
    let scale = (0..m)
        .map(|i| a[i][i].abs())
        .fold(0.0f64, f64::max)
        .max(1e-300);
    for k in 0..m {
        let p = (k..m).max_by(|&i, &j| a[i][k].abs().total_cmp(&a[j][k].abs()))?;
        if a[p][k].abs() <= 1e-14 * scale {
            return None;
        }
        a.swap(k, p);
        x.swap(k, p);
        for i in k + 1..m {
            let c = a[i][k] / a[k][k];
            for q in k..m {
                a[i][q] -= c * a[k][q];
            }
            x[i] -= c * x[k];
        }
    }
    for k in (0..m).rev() {
        let mut s = x[k];
        for q in k + 1..m {
            s -= a[k][q] * x[q];
        }
        x[k] = s / a[k][k];
    }
    Some(x)
}
