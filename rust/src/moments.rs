//! MSPH moment matrices (equation 4 of the seed paper) and their per-particle
//! solution into stencil weights.
//!
//! For particle i with neighbours j (i included), offsets are made
//! dimensionless, s_j = (x_j - x_i) / h_i, and volumes Vt_j = V_j / h_i^D. With
//! test functions psi_k (W and its derivatives, in s) and Taylor monomials
//! phi_l (1, s_a, s_a^2 / 2, s_a s_b), the system is
//!
//! ```text
//!   B_kl = sum_j psi_k(s_j) phi_l(s_j) Vt_j,      B Ft = L,   L_k = sum_j psi_k(s_j) f_j Vt_j
//! ```
//!
//! where Ft_m = h_i^{|m|} d^m f (x_i). Because Ft is linear in f_j, each
//! derivative is a stencil: d^m f(x_i) = sum_j w^m_ij f_j with
//! `w^m_ij = h_i^-|m| Vt_j sum_k (B^-1)_mk psi_k(s_j)`.
//!
//! Scaling matters: the raw B has a condition number ~ h^-4 (order 2), about
//! 1e17 for a well-spaced lattice in metres; the scaled one is O(10-100) there,
//! so only the scaled condition number is a meaningful diagnostic. It is the
//! exact 1-norm condition number ||B||_1 ||B^-1||_1 (the inverse is formed
//! anyway, by LU with partial pivoting).
//!
//! Slot layout (the same for B's rows, columns and the derivatives returned):
//! value; gradient (x, y, z); for order 2 the Hessian diagonal (xx, yy, zz) and
//! then the mixed terms (xy, xz, yz). Order 1's slots are a prefix of order 2's.

use nalgebra::{Const, DimMin};

use crate::cloud::Cloud;
use crate::error::{CoreError, Result};
use crate::kernel::Kernel;
use crate::neighbours::NeighbourList;

pub mod lanes;

/// Number of unknowns of an order-`order` system in `dim` dimensions.
pub fn system_size(dim: usize, order: usize) -> usize {
    match order {
        0 => 1,
        1 => 1 + dim,
        _ => 1 + dim + dim * (dim + 1) / 2,
    }
}

/// Column names of the derivatives, in slot order (f, f_x, ..., f_xy).
pub fn derivative_names(dim: usize, order: usize) -> Result<Vec<String>> {
    const AXES: [&str; 3] = ["x", "y", "z"];
    if !(1..=3).contains(&dim) {
        return Err(CoreError::input(
            "points",
            format!("dimension must be 1, 2 or 3, got {dim}"),
        ));
    }
    if !(1..=2).contains(&order) {
        return Err(CoreError::input(
            "order",
            format!("order must be 1 (value and gradient) or 2 (with the Hessian), got {order}"),
        ));
    }
    let mut names = vec!["f".to_string()];
    names.extend(AXES[..dim].iter().map(|a| format!("f_{a}")));
    if order == 2 {
        names.extend(AXES[..dim].iter().map(|a| format!("f_{a}{a}")));
        for a in 0..dim {
            for b in a + 1..dim {
                names.push(format!("f_{}{}", AXES[a], AXES[b]));
            }
        }
    }
    Ok(names)
}

/// Derivative order of each slot (0, 1 or 2), in slot order.
pub fn slot_orders(dim: usize, m: usize) -> Vec<i32> {
    (0..m)
        .map(|k| match k {
            0 => 0,
            k if k <= dim => 1,
            _ => 2,
        })
        .collect()
}

/// Taylor monomials phi_l(s) in slot order.
#[inline]
fn monomials<const D: usize, const M: usize>(s: &[f64; D]) -> [f64; M] {
    let mut phi = [0.0; M];
    phi[0] = 1.0;
    phi[1..=D].copy_from_slice(s);
    if M > 1 + D {
        let mut k = 1 + 2 * D;
        for a in 0..D {
            phi[1 + D + a] = 0.5 * s[a] * s[a];
            for b in a + 1..D {
                phi[k] = s[a] * s[b];
                k += 1;
            }
        }
    }
    phi
}

/// Test functions psi_k(s) (unnormalised kernel and its derivatives in s),
/// slot order, from the kernel's radial triple `(f, g, dq)` at |s|^2
/// ([`Kernel::radial_q2`]).
#[inline]
fn test_functions<const D: usize, const M: usize>(
    radial: (f64, f64, f64),
    s: &[f64; D],
) -> [f64; M] {
    let (f, g, dq) = radial;
    let mut psi = [0.0; M];
    psi[0] = f;
    for a in 0..D {
        psi[1 + a] = g * s[a];
    }
    if M > 1 + D {
        // Hessian g I + c s s^T
        let mut k = 1 + 2 * D;
        for a in 0..D {
            psi[1 + D + a] = g + dq * s[a] * s[a];
            for b in a + 1..D {
                psi[k] = dq * s[a] * s[b];
                k += 1;
            }
        }
    }
    psi
}

/// Reusable buffer of the moment assembly (no allocation per particle):
/// `psi` holds `psi_k(s_j) Vt_j` per neighbour after [`solve`].
#[derive(Default)]
pub struct Scratch<const M: usize> {
    pub psi: Vec<[f64; M]>,
}

/// Why a particle's system could not be used at the order tried.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Failure {
    /// Fewer neighbours (i included) than unknowns.
    TooFewNeighbours,
    /// LU found an exactly singular matrix.
    Singular,
    /// Condition number above the threshold (or not finite).
    IllConditioned,
}

/// One particle's neighbourhood in dimensionless form.
pub struct Neighbourhood<'a, const D: usize> {
    pub xi: [f64; D],
    pub h: f64,
    pub points: &'a [[f64; D]],
    pub neighbours: &'a [u32],
    /// volumes V_j (any common scale)
    pub volumes: &'a [f64],
}

impl<'a, const D: usize> Neighbourhood<'a, D> {
    /// Particle i's neighbourhood in `cloud` (its neighbours from `nbrs`).
    pub fn of(cloud: &'a Cloud<D>, nbrs: &'a NeighbourList, volumes: &'a [f64], i: usize) -> Self {
        Self {
            xi: cloud.points[i],
            h: cloud.h[i],
            points: &cloud.points,
            neighbours: nbrs.of(i),
            volumes,
        }
    }
}

/// What [`solve`] gives: the condition number and the scaled inverse, or why
/// the system failed with its condition number.
pub type Solved<const M: usize> = std::result::Result<(f64, [[f64; M]; M]), (Failure, f64)>;

/// Solve particle i's order-M system. On success returns the condition number
/// and the inverse with row m scaled by h_i^-|m| (so that
/// `w^m_j = sum_k inv[m][k] psi_k(s_j) Vt_j` is in physical units), and
/// leaves `psi_k(s_j) Vt_j` for every neighbour in `scratch.psi`. On failure returns
/// why, with the condition number (infinite when singular or short).
#[inline(always)]
pub fn solve<const D: usize, const M: usize>(
    kernel: &Kernel,
    nb: &Neighbourhood<'_, D>,
    max_condition: f64,
    scratch: &mut Scratch<M>,
) -> Solved<M>
where
    Const<M>: DimMin<Const<M>, Output = Const<M>>,
{
    let count = nb.neighbours.len();
    if count < M {
        return Err((Failure::TooFewNeighbours, f64::INFINITY));
    }
    let inv_h = 1.0 / nb.h;
    let vol_scale = inv_h.powi(D as i32);
    let psi_buf = &mut scratch.psi;
    psi_buf.clear();
    psi_buf.resize(count, [0.0; M]);
    // plain arrays in the hot loop (no bounds checks, no pushes)
    let mut b = [[0.0f64; M]; M];
    for (psi_out, &j) in psi_buf.iter_mut().zip(nb.neighbours) {
        let xj = &nb.points[j as usize];
        let mut s = [0.0; D];
        let mut q2 = 0.0;
        for a in 0..D {
            s[a] = (xj[a] - nb.xi[a]) * inv_h;
            q2 += s[a] * s[a];
        }
        let v = nb.volumes[j as usize] * vol_scale;
        let mut psi = test_functions::<D, M>(kernel.radial_q2(q2), &s);
        for p in psi.iter_mut() {
            *p *= v;
        }
        let phi = monomials::<D, M>(&s);
        for (row, p) in b.iter_mut().zip(&psi) {
            for (bkl, f) in row.iter_mut().zip(&phi) {
                *bkl += p * f;
            }
        }
        *psi_out = psi;
    }
    let norm_b = norm_1(&b);
    let Some(mut inv) = invert(b) else {
        return Err((Failure::Singular, f64::INFINITY));
    };
    let cond = norm_b * norm_1(&inv);
    if !(cond.is_finite() && cond <= max_condition) {
        return Err((Failure::IllConditioned, cond));
    }
    for (m, row) in inv.iter_mut().enumerate() {
        let scale = match m {
            0 => 1.0,
            m if m <= D => inv_h,
            _ => inv_h * inv_h,
        };
        for x in row.iter_mut() {
            *x *= scale;
        }
    }
    Ok((cond, inv))
}

/// In-place Gauss-Jordan inversion with partial (row) pivoting, M^3
/// multiply-adds, fully unrolled for a fixed M. `None` on an exactly zero
/// pivot; near-singular systems are caught by the condition number.
/// (Checked against nalgebra's LU inverse in the tests.)
#[inline(always)]
pub fn invert<const M: usize>(mut a: [[f64; M]; M]) -> Option<[[f64; M]; M]> {
    let mut perm = [0usize; M];
    for k in 0..M {
        let mut p = k;
        let mut best = a[k][k].abs();
        for (i, row) in a.iter().enumerate().skip(k + 1) {
            if row[k].abs() > best {
                best = row[k].abs();
                p = i;
            }
        }
        if best == 0.0 || !best.is_finite() {
            return None;
        }
        a.swap(k, p);
        perm[k] = p;
        let piv = 1.0 / a[k][k];
        a[k][k] = 1.0;
        for x in a[k].iter_mut() {
            *x *= piv;
        }
        let pivot_row = a[k];
        for (i, row) in a.iter_mut().enumerate() {
            if i != k {
                let f = row[k];
                row[k] = 0.0;
                for (x, y) in row.iter_mut().zip(&pivot_row) {
                    *x -= f * y;
                }
            }
        }
    }
    // undo the row swaps as column swaps, last first
    for k in (0..M).rev() {
        if perm[k] != k {
            for row in a.iter_mut() {
                row.swap(k, perm[k]);
            }
        }
    }
    Some(a)
}

/// Stencil weights of every slot: `weights[n * stride + m] = sum_k inv[m][k] psi_nk`.
#[inline]
pub fn weights_into<const M: usize>(
    inv: &[[f64; M]; M],
    psi: &[[f64; M]],
    weights: &mut [f64],
    stride: usize,
) {
    for (n, p) in psi.iter().enumerate() {
        let w = &mut weights[n * stride..n * stride + M];
        for (wm, row) in w.iter_mut().zip(inv) {
            *wm = row.iter().zip(p).map(|(a, b)| a * b).sum();
        }
    }
}

/// One combined stencil `out_n = sum_k c_k psi_nk` (c = a sum of rows of the
/// scaled inverse): M multiply-adds per neighbour instead of M^2.
#[inline]
pub fn combined_into<const M: usize>(c: &[f64; M], psi: &[[f64; M]], out: &mut [f64]) {
    for (o, p) in out.iter_mut().zip(psi) {
        *o = c.iter().zip(p).map(|(a, b)| a * b).sum();
    }
}

/// Shepard (normalised kernel) weights for the value slot: w_j = W_j V_j / sum W V.
/// Always defined: i itself contributes W(0) V_i > 0.
pub fn shepard<const D: usize>(
    kernel: &Kernel,
    nb: &Neighbourhood<'_, D>,
    weights: &mut [f64],
    stride: usize,
) {
    let inv_h = 1.0 / nb.h;
    let mut total = 0.0;
    for (n, &j) in nb.neighbours.iter().enumerate() {
        let xj = &nb.points[j as usize];
        let mut q2 = 0.0;
        for a in 0..D {
            let d = (xj[a] - nb.xi[a]) * inv_h;
            q2 += d * d;
        }
        let w = kernel.radial_q2(q2).0 * nb.volumes[j as usize];
        weights[n * stride] = w;
        total += w;
    }
    for n in 0..nb.neighbours.len() {
        weights[n * stride] /= total;
    }
}

/// Maximum absolute column sum.
#[inline(always)]
fn norm_1<const M: usize>(a: &[[f64; M]; M]) -> f64 {
    let mut best = 0.0f64;
    for l in 0..M {
        let mut s = 0.0;
        for row in a {
            s += row[l].abs();
        }
        // NaN propagates (f64::max would drop it): a NaN inverse is never accepted
        if s.is_nan() {
            return f64::NAN;
        }
        best = best.max(s);
    }
    best
}

#[cfg(test)]
mod tests {
    use super::invert;
    use nalgebra::SMatrix;

    #[test]
    fn gauss_jordan_matches_nalgebra_lu() {
        let mut u = crate::testing::uniform(7);
        let mut rnd = || u() - 0.5;
        for _ in 0..200 {
            let mut a = [[0.0; 6]; 6];
            for row in a.iter_mut() {
                for x in row.iter_mut() {
                    *x = rnd();
                }
            }
            a[0][0] = 0.0; // forces a row swap
            let ours = invert(a).unwrap();
            let m = SMatrix::<f64, 6, 6>::from_fn(|i, j| a[i][j]);
            let theirs = m.lu().try_inverse().unwrap();
            let scale = theirs.abs().max();
            for i in 0..6 {
                for j in 0..6 {
                    assert!((ours[i][j] - theirs[(i, j)]).abs() < 1e-10 * scale.max(1.0));
                }
            }
        }
        assert!(invert([[1.0, 2.0], [2.0, 4.0]]).is_none());
    }
}
