//! Non-negative least squares for the small dense problems of the positive
//! stencils: minimise `1/2 ||A w - b||^2 + 1/2 sum_j reg_j w_j^2` subject to
//! `w >= 0`, with `A` short and wide (m <= 9 moment conditions, n columns:
//! one per neighbour, up to thousands in a degenerate cloud).
//!
//! The regularised problem is strictly convex, and its dual lives in the m
//! dimensions of the moment conditions, not the n of the weights: with
//! `lambda = b - A w` (the residual) the optimality conditions are
//! `w_j = max(0, a_j . lambda) / reg_j`, and lambda minimises the strictly
//! convex, piecewise quadratic
//!
//! ```text
//!   phi(lambda) = 1/2 |lambda|^2 - b . lambda + 1/2 sum_j max(0, a_j . lambda)^2 / reg_j
//! ```
//!
//! Semismooth Newton with an Armijo line search on `phi` converges from any
//! start (the Hessian `I + sum_active a_j a_j^T / reg_j` is positive definite),
//! each iteration costing O(n m^2). The weights are non-negative by
//! construction even if the iteration is stopped early, so every stencil stays
//! an M-matrix row. (An active-set Lawson-Hanson on the n x n normal equations
//! cost milliseconds a particle when hundreds of particles neighbour each other.)

/// Most moment conditions handled (3D: 3 first + 6 second moments).
const M: usize = 9;

/// Solve; `a` is row-major `m x n`, `reg` the n diagonal penalty weights
/// (dimensionless, > 0; smaller values are raised to 1e-14). Returns the
/// weights and the residual `||A w - b||`. For `m > 9` (no caller) the
/// weights are zero.
pub fn solve(a: &[f64], m: usize, n: usize, b: &[f64], reg: &[f64]) -> (Vec<f64>, f64) {
    let mut w = vec![0.0; n];
    if m <= M && n > 0 {
        let inv: Vec<f64> = reg.iter().map(|&r| 1.0 / r.max(1e-14)).collect();
        let lam = dual_minimum(a, m, n, b, &inv);
        for (j, wj) in w.iter_mut().enumerate() {
            *wj = inv[j] * dot_col(a, m, n, j, &lam).max(0.0);
        }
    }
    let residual = (0..m)
        .map(|r| {
            let v: f64 = (0..n).map(|j| a[r * n + j] * w[j]).sum::<f64>() - b[r];
            v * v
        })
        .sum::<f64>()
        .sqrt();
    (w, residual)
}

/// `a_j . lambda` for column j.
#[inline]
fn dot_col(a: &[f64], m: usize, n: usize, j: usize, lam: &[f64; M]) -> f64 {
    (0..m).map(|r| a[r * n + j] * lam[r]).sum()
}

/// The dual objective `phi` and its gradient at lambda.
fn phi_and_gradient(
    a: &[f64],
    m: usize,
    n: usize,
    b: &[f64],
    inv: &[f64],
    lam: &[f64; M],
) -> (f64, [f64; M]) {
    let mut g = [0.0; M];
    let mut phi = 0.0;
    for r in 0..m {
        g[r] = lam[r] - b[r];
        phi += 0.5 * lam[r] * lam[r] - b[r] * lam[r];
    }
    for j in 0..n {
        let t = dot_col(a, m, n, j, lam);
        if t > 0.0 {
            let wj = inv[j] * t;
            phi += 0.5 * wj * t;
            for r in 0..m {
                g[r] += a[r * n + j] * wj;
            }
        }
    }
    (phi, g)
}

/// Minimise `phi` by semismooth Newton from lambda = 0 (where every column
/// counts as active, so the first step is the unconstrained regularised
/// least-squares point). Stops at a gradient of 1e-13 |b|, when the line
/// search can no longer strictly decrease `phi` (round-off: the weights are
/// recovered from lambda through `1 / reg_j`, up to 1e14, so near the optimum
/// the gradient is only known to about `eps / min reg`), or after 100 steps.
fn dual_minimum(a: &[f64], m: usize, n: usize, b: &[f64], inv: &[f64]) -> [f64; M] {
    let bnorm = b[..m].iter().map(|x| x * x).sum::<f64>().sqrt();
    let mut lam = [0.0; M];
    let (mut phi, mut g) = phi_and_gradient(a, m, n, b, inv, &lam);
    for _ in 0..100 {
        let gnorm = g[..m].iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(gnorm > 1e-13 * bnorm) {
            break; // converged (or a non-finite input: stop, weights stay finite or zero)
        }
        // Hessian: I + sum over active columns (t >= 0) of a_j a_j^T / reg_j
        let mut hess = [[0.0; M]; M];
        for (r, row) in hess.iter_mut().enumerate().take(m) {
            row[r] = 1.0;
        }
        for j in 0..n {
            if dot_col(a, m, n, j, &lam) >= 0.0 {
                for p in 0..m {
                    let ap = a[p * n + j] * inv[j];
                    for q in 0..=p {
                        hess[p][q] += ap * a[q * n + j];
                    }
                }
            }
        }
        let Some(step) = cholesky_solve(&mut hess, &g, m) else {
            break;
        };
        let slope: f64 = (0..m).map(|r| g[r] * step[r]).sum();
        let mut t = 1.0;
        let mut moved = false;
        while t > 1e-12 {
            let mut trial = lam;
            for r in 0..m {
                trial[r] -= t * step[r];
            }
            let (phi_t, g_t) = phi_and_gradient(a, m, n, b, inv, &trial);
            if phi_t < phi - 1e-4 * t * slope {
                (lam, phi, g, moved) = (trial, phi_t, g_t, true);
                break;
            }
            t *= 0.5;
        }
        if !moved {
            break; // no decrease left at round-off level
        }
    }
    lam
}

/// Solve `H x = g` for the symmetric positive definite `H` (lower triangle
/// given) by Cholesky; `None` if a pivot is not positive (non-finite input).
fn cholesky_solve(h: &mut [[f64; M]; M], g: &[f64; M], m: usize) -> Option<[f64; M]> {
    for p in 0..m {
        for q in 0..=p {
            let mut s = h[p][q];
            for k in 0..q {
                s -= h[p][k] * h[q][k];
            }
            if p == q {
                if !(s > 0.0) {
                    return None;
                }
                h[p][p] = s.sqrt();
            } else {
                h[p][q] = s / h[q][q];
            }
        }
    }
    let mut x = *g;
    for p in 0..m {
        for k in 0..p {
            x[p] -= h[p][k] * x[k];
        }
        x[p] /= h[p][p];
    }
    for p in (0..m).rev() {
        for k in p + 1..m {
            x[p] -= h[k][p] * x[k];
        }
        x[p] /= h[p][p];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    #[test]
    fn recovers_a_feasible_nonnegative_solution() {
        // 2 equations, 4 unknowns: w = (1, 0, 2, 0) is feasible
        let a = [1.0, 1.0, 0.0, 2.0, 0.0, 1.0, 1.0, -1.0];
        let b = [1.0, 2.0];
        let (w, res) = super::solve(&a, 2, 4, &b, &[1e-12; 4]);
        assert!(res < 1e-5, "{res}");
        assert!(w.iter().all(|&x| x >= 0.0));
    }

    #[test]
    fn infeasible_problem_gives_the_least_squares_point() {
        // w >= 0 with w = -1 wanted: the best is w = 0
        let (w, res) = super::solve(&[1.0], 1, 1, &[-1.0], &[0.0]);
        assert_eq!(w, vec![0.0]);
        assert!((res - 1.0).abs() < 1e-12);
    }

    /// Optimality of the regularised problem: w >= 0, and no single weight
    /// moved by +-1e-4 (staying >= 0) lowers `1/2 |A w - b|^2 + 1/2 sum reg w^2`
    /// by more than 1e-12 (a wrong active set or a gradient of 1e-8 or more
    /// would; the dual's round-off, a gradient of ~1e-7 at most, gives a
    /// change of ~1e-11 against the 1e-8 curvature term).
    fn assert_optimal(a: &[f64], m: usize, n: usize, b: &[f64], reg: &[f64], w: &[f64]) {
        let f = |w: &[f64]| -> f64 {
            let r2: f64 = (0..m)
                .map(|i| ((0..n).map(|j| a[i * n + j] * w[j]).sum::<f64>() - b[i]).powi(2))
                .sum();
            0.5 * r2 + 0.5 * (0..n).map(|j| reg[j] * w[j] * w[j]).sum::<f64>()
        };
        let f0 = f(w);
        let mut trial = w.to_vec();
        for j in 0..n {
            assert!(w[j] >= 0.0);
            for delta in [1e-4, -1e-4] {
                if w[j] + delta < 0.0 {
                    continue;
                }
                trial[j] = w[j] + delta;
                assert!(
                    f(&trial) > f0 - 1e-12,
                    "column {j}, step {delta}: {} < {f0}",
                    f(&trial)
                );
                trial[j] = w[j];
            }
        }
    }

    #[test]
    fn random_wide_problems_meet_the_optimality_conditions() {
        // one-sided (infeasible) and two-sided (feasible) stencil-like systems,
        // from 3 to 600 columns
        let mut lcg = crate::testing::uniform(7);
        for &(n, one_sided) in &[
            (3, false),
            (12, true),
            (40, false),
            (150, true),
            (600, false),
        ] {
            let m = 5;
            let mut a = vec![0.0; m * n];
            for j in 0..n {
                let x = 2.0 * lcg() - if one_sided { 0.0 } else { 1.0 };
                let y = 2.0 * lcg() - 1.0;
                for (r, v) in [x, y, x * x, x * y, y * y].into_iter().enumerate() {
                    a[r * n + j] = v;
                }
            }
            let b = [0.0, 0.0, 2.0, 0.0, 2.0];
            let reg: Vec<f64> = (0..n).map(|_| 1e-11 * (1.0 + 100.0 * lcg())).collect();
            let (w, res) = super::solve(&a, m, n, &b, &reg);
            assert_optimal(&a, m, n, &b, &reg, &w);
            assert!(res.is_finite());
        }
    }
}
