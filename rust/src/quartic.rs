//! The fourth-order Laplacian: stencils exact for every polynomial of degree <= 4.
//!
//! For particle i the weights are those of the kernel-weighted least-squares
//! fit of the differences to a polynomial without constant term,
//!
//! ```text
//!   T_j - T_i ~ p(s_j) = sum_{1 <= |a| <= 4} c_a s_j^a,   s_j = (x_j - x_i) / h_i,
//!   minimising sum_j W_ij (T_j - T_i - p(s_j))^2,
//! ```
//!
//! whose Laplacian at x_i is the stencil: planar `sum_a p_aa`, axisymmetric
//! (x = r, y = z) `p_rr + p_r / r_i + p_zz`, on the axis its limit
//! `2 p_rr + p_zz`. With `P` the monomials of the neighbours (rows) and `l`
//! the Laplacian's functional of the coefficients, `L T_i = sum_j g_j (T_j - T_i)`
//! with `g = W P (P^T W P)^-1 l`: one Cholesky of the m x m normal matrix
//! (m = 4, 14, 34 in 1D, 2D, 3D) and one solve per particle. As in
//! [`crate::positive`], the axisymmetric cloud is mirrored across the axis
//! (a ghost of j at (-r_j, z_j), T even in r), so axis neighbourhoods are full.
//!
//! Exact for quartics wherever the fit is well posed, so fourth order on
//! lattices (symmetric neighbourhoods cancel the fifth-order term; 4.00
//! measured, rust/tests/quartic.rs) and third order expected on irregular
//! clouds (the fifth-order term no longer cancels; not measured here). The fit needs a well-spread neighbourhood: in
//! 2D h >= 1.6 dx (support 3.2 dx, ~37 neighbours); below that the fits are
//! refused (h <= 1.4 dx), or those kept are too few for fourth order (see
//! [`MIN_POINTS`]).
//!
//! A row is not an M-matrix row (it has negative off-diagonal weights), so it
//! is kept only where it is close to one: a well-conditioned fit (every
//! Cholesky pivot above [`PIVOT_TOLERANCE`] of its diagonal entry) with a
//! negative diagonal and `sum_{j != i} |g_j| <= MAX_OFF_RATIO |g_ii|`
//! (1.29-1.36 on lattice rows at h = 1.6-2 dx, boundaries and the axis
//! included; one-sided or clustered fits, which are the ones with growing
//! modes, reach 2-50). Elsewhere the caller takes the particle's M-matrix row
//! ([`crate::positive`]): stable, second order. Growing modes are not excluded
//! by construction: the heat solver proves their absence with an energy
//! estimate or refuses the operator after its spectrum check.

use std::cell::RefCell;

use crate::kernel::Kernel;
use crate::moments::Neighbourhood;
use crate::operators::{Geometry, AXIS_TOLERANCE};
use crate::positive::for_each_fitted_offset;
use crate::scratch;

/// Smallest accepted Cholesky pivot of the normal matrix, relative to its
/// diagonal entry (1 - R^2 of that monomial regressed on the earlier ones).
pub const PIVOT_TOLERANCE: f64 = 1e-10;

/// Largest accepted `sum_{j != i} |g_j| / |g_ii|` of a row (see the module docs).
pub const MAX_OFF_RATIO: f64 = 1.5;

/// Fewest fitted points (ghosts included) per monomial, as a ratio: 3/2
/// (21 points in 2D). A fit barely determined by its points is exact for
/// quartics but noisy on everything else: at h = 1.2-1.4 dx (20 lattice
/// neighbours for 14 monomials) rows mixed with the default ones gave first
/// order on the Bessel case; this rule refuses them all there (the default
/// form's bits). At 1.45-1.5 dx (24-28 points) most rows are accepted but the
/// mixture is still second order (2.07 at 1.5 dx); h >= 1.6 dx gives fourth.
const MIN_POINTS: (usize, usize) = (3, 2);

/// Highest total degree of the fit.
const DEGREE: usize = 4;

/// Per-thread buffers, reused from particle to particle.
#[derive(Default)]
struct Scratch {
    /// exponents of the monomials, D per monomial (the same for every
    /// particle of a dimension; its length, M D, tells which D)
    exponents: Vec<usize>,
    /// every exponent vector of total degree <= 2 DEGREE in lexicographic
    /// order, as runs of the last exponent (0..len) after a prefix of the
    /// others: the moments sum_j W_j s_j^e are accumulated run by run
    runs: Vec<Run>,
    /// the normal matrix's entry (a, b) is the moment `pair[a * M + b]`
    pair: Vec<usize>,
    /// the moments, in that order
    moments: Vec<f64>,
    /// neighbour slot of each fitted point (ghosts share their particle's slot)
    slots: Vec<usize>,
    /// kernel weight of each fitted point
    weights: Vec<f64>,
    /// monomials of each fitted point, M per point
    rows: Vec<f64>,
}

/// A run of [`Scratch::runs`]: exponents of the first D - 1 variables, and
/// where its moments start and how many (the last exponent 0..len).
#[derive(Clone, Copy, Default)]
struct Run {
    prefix: [usize; 2],
    start: usize,
    len: usize,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// Exponents of every monomial of total degree 1..=DEGREE in `dim` variables,
/// `dim` per monomial, by increasing degree.
fn exponents(dim: usize) -> Vec<usize> {
    let mut out = Vec::new();
    let mut e = vec![0usize; dim];
    // all exponent vectors with entries <= DEGREE, in odometer order, kept by degree
    for degree in 1..=DEGREE {
        e.iter_mut().for_each(|x| *x = 0);
        loop {
            if e.iter().sum::<usize>() == degree {
                out.extend_from_slice(&e);
            }
            // next vector
            let mut a = 0;
            loop {
                if a == dim {
                    break;
                }
                e[a] += 1;
                if e[a] <= degree {
                    break;
                }
                e[a] = 0;
                a += 1;
            }
            if a == dim {
                break;
            }
        }
    }
    out
}

/// The runs of every exponent vector of `dim <= 3` variables with total
/// degree <= 2 DEGREE (lexicographic, the last variable innermost), and the
/// index among them of each product of two monomials of `exponents`
/// (row-major, m x m).
fn products(exponents: &[usize], dim: usize) -> (Vec<Run>, Vec<usize>) {
    let top = 2 * DEGREE;
    let mut runs = Vec::new();
    let mut start = 0;
    // prefixes of the first dim - 1 exponents (none in 1D), lexicographic
    let prefixes: Vec<[usize; 2]> = match dim {
        1 => vec![[0, 0]],
        2 => (0..=top).map(|p| [p, 0]).collect(),
        _ => (0..=top)
            .flat_map(|p| (0..=top - p).map(move |q| [p, q]))
            .collect(),
    };
    for prefix in prefixes {
        let len = top + 1 - prefix.iter().sum::<usize>();
        runs.push(Run { prefix, start, len });
        start += len;
    }
    let index = |e: &[usize]| -> usize {
        let (head, last) = e.split_at(dim - 1);
        let mut p = [0usize; 2];
        p[..dim - 1].copy_from_slice(head);
        let run = runs
            .iter()
            .find(|r| r.prefix == p)
            .expect("every prefix has a run");
        run.start + last[0]
    };
    let m = exponents.len() / dim;
    let mut pair = Vec::with_capacity(m * m);
    for a in exponents.chunks_exact(dim) {
        for b in exponents.chunks_exact(dim) {
            let e: Vec<usize> = a.iter().zip(b).map(|(x, y)| x + y).collect();
            pair.push(index(&e));
        }
    }
    (runs, pair)
}

/// Write particle i's fourth-order Laplacian weights (physical units, one per
/// neighbour slot, the diagonal at i's own slot) into `out` and return true;
/// false (with `out` unspecified) where the fit is not accepted (see the
/// module docs): the caller then writes the M-matrix row.
pub fn laplacian_weights<const D: usize>(
    kernel: &Kernel,
    i: usize,
    nb: &Neighbourhood<'_, D>,
    geometry: Geometry,
    out: &mut [f64],
) -> bool {
    // the system's size as a constant, so its loops unroll and vectorise
    scratch::with(&SCRATCH, |s| match D {
        1 => fit::<D, 4>(kernel, i, nb, geometry, out, s),
        2 => fit::<D, 14>(kernel, i, nb, geometry, out, s),
        3 => fit::<D, 34>(kernel, i, nb, geometry, out, s),
        _ => false, // (runs of prefixes hold at most 2 exponents)
    })
}

/// [`laplacian_weights`] for M monomials (M = the number of exponents of D variables).
fn fit<const D: usize, const M: usize>(
    kernel: &Kernel,
    i: usize,
    nb: &Neighbourhood<'_, D>,
    geometry: Geometry,
    out: &mut [f64],
    scratch: &mut Scratch,
) -> bool {
    let h = nb.h;
    if !(h > 0.0 && h.is_finite()) {
        return false;
    }
    let axi = geometry == Geometry::Axisymmetric && D == 2;
    let r_i = nb.xi[0];
    let on_axis = axi && r_i <= AXIS_TOLERANCE * h;
    if scratch.exponents.len() != M * D {
        scratch.exponents = exponents(D);
        if scratch.exponents.len() != M * D {
            return false; // not reached: M is the count for D
        }
        (scratch.runs, scratch.pair) = products(&scratch.exponents, D);
    }
    let Scratch {
        exponents,
        slots,
        weights,
        rows,
        runs,
        pair,
        moments,
        ..
    } = scratch;
    moments.clear();
    moments.resize(runs.last().map_or(0, |r| r.start + r.len), 0.0);
    let mut exps = [[0usize; D]; M];
    for (e, c) in exps.iter_mut().zip(exponents.chunks_exact(D)) {
        e.copy_from_slice(c);
    }
    slots.clear();
    weights.clear();
    rows.clear();
    let w0 = kernel.radial_q2(0.0).0;
    let mut push = |slot: usize, s: [f64; D]| {
        let q2: f64 = s.iter().map(|x| x * x).sum();
        if q2 > 4.0 {
            return; // beyond the support (a neighbour found by its own, larger h)
        }
        let w = kernel.radial_q2(q2).0 / w0;
        if !(w > 0.0) {
            return;
        }
        slots.push(slot);
        weights.push(w);
        // powers s_a^0..=s_a^(2 DEGREE), then each monomial as their product
        let mut pw = [[1.0; 2 * DEGREE + 1]; D];
        for a in 0..D {
            for p in 1..=2 * DEGREE {
                pw[a][p] = pw[a][p - 1] * s[a];
            }
        }
        let mut mono = [0.0; M];
        for (v, e) in mono.iter_mut().zip(&exps) {
            *v = 1.0;
            for a in 0..D {
                *v *= pw[a][e[a]];
            }
        }
        rows.extend_from_slice(&mono);
        // moments run by run: contiguous, independent sums
        let last = &pw[D - 1];
        for run in runs.iter() {
            let mut wp = w;
            for a in 0..D - 1 {
                wp *= pw[a][run.prefix[a]];
            }
            let out = &mut moments[run.start..run.start + run.len];
            for (m, p) in out.iter_mut().zip(last) {
                *m += wp * p;
            }
        }
    };
    let Some(self_slot) = for_each_fitted_offset(i, nb, axi, &mut push) else {
        return false;
    };
    if MIN_POINTS.1 * slots.len() < MIN_POINTS.0 * M {
        return false;
    }
    // normal matrix P^T W P: entry (a, b) is the moment of monomial a times b
    let mut normal = [[0.0; M]; M];
    for (a, row) in normal.iter_mut().enumerate() {
        for (b, x) in row.iter_mut().enumerate() {
            *x = moments[pair[a * M + b]];
        }
    }
    if !cholesky::<M>(&mut normal) {
        return false;
    }
    // the Laplacian functional of the coefficients (in h^-2 units)
    let mut y = [0.0; M];
    for (c, e) in exps.iter().enumerate() {
        let degree: usize = e.iter().sum();
        if degree == 2 {
            if let Some(a) = e.iter().position(|&x| x == 2) {
                y[c] = if on_axis && a == 0 { 4.0 } else { 2.0 };
            }
        } else if degree == 1 && axi && !on_axis && e[0] == 1 {
            y[c] = h / r_i;
        }
    }
    solve_cholesky::<M>(&normal, &mut y);
    out.fill(0.0);
    let inv_h2 = 1.0 / (h * h);
    let mut diag = 0.0;
    for ((p, &w), &slot) in rows.chunks_exact(M).zip(weights.iter()).zip(slots.iter()) {
        let g = w * p.iter().zip(y.iter()).map(|(a, b)| a * b).sum::<f64>() * inv_h2;
        out[slot] += g;
        diag -= g;
    }
    out[self_slot] += diag;
    let centre = out[self_slot];
    let off: f64 = out
        .iter()
        .enumerate()
        .filter(|&(s, _)| s != self_slot)
        .map(|(_, w)| w.abs())
        .sum();
    centre < 0.0 && centre.is_finite() && off.is_finite() && off <= MAX_OFF_RATIO * -centre
}

/// Cholesky factor in place of the symmetric matrix `a`: its lower triangle
/// becomes L (A = L L^T). False on a pivot below [`PIVOT_TOLERANCE`] of its
/// diagonal entry (or not finite).
fn cholesky<const M: usize>(a: &mut [[f64; M]; M]) -> bool {
    for j in 0..M {
        let diag = a[j][j];
        let mut d = diag;
        for k in 0..j {
            d -= a[j][k] * a[j][k];
        }
        if !(d.is_finite() && d > PIVOT_TOLERANCE * diag) {
            return false;
        }
        let l = d.sqrt();
        a[j][j] = l;
        for r in j + 1..M {
            let mut s = a[r][j];
            for k in 0..j {
                s -= a[r][k] * a[j][k];
            }
            a[r][j] = s / l;
        }
    }
    true
}

/// Overwrite `b` with `(L L^T)^-1 b` from [`cholesky`]'s factor.
fn solve_cholesky<const M: usize>(a: &[[f64; M]; M], b: &mut [f64; M]) {
    for r in 0..M {
        let mut s = b[r];
        for k in 0..r {
            s -= a[r][k] * b[k];
        }
        b[r] = s / a[r][r];
    }
    for r in (0..M).rev() {
        let mut s = b[r];
        for k in r + 1..M {
            s -= a[k][r] * b[k];
        }
        b[r] = s / a[r][r];
    }
}
