//! Non-negative least squares for the small dense problems of the positive
//! stencils: minimise `||A w - b||^2 + eps ||D w||^2` subject to `w >= 0`
//! (Lawson & Hanson's active-set method, on the normal equations, which the
//! diagonal regularisation `D` keeps positive definite).

/// Solve; `a` is row-major `m x n`, `reg` the n diagonal entries of `eps D^2`.
/// Returns the weights and the residual `||A w - b||`.
pub fn solve(a: &[f64], m: usize, n: usize, b: &[f64], reg: &[f64]) -> (Vec<f64>, f64) {
    // Gram matrix Q = A^T A + diag(reg), c = A^T b
    let mut q = vec![0.0; n * n];
    let mut c = vec![0.0; n];
    for r in 0..m {
        let row = &a[r * n..(r + 1) * n];
        for i in 0..n {
            c[i] += row[i] * b[r];
            for j in 0..n {
                q[i * n + j] += row[i] * row[j];
            }
        }
    }
    for i in 0..n {
        q[i * n + i] += reg[i];
    }
    let mut w = vec![0.0; n];
    let mut passive = vec![false; n];
    let mut z = vec![0.0; n];
    // Each outer pass frees one variable; a solution needs about as many
    // positive weights as there are moment conditions (m), so the passes are
    // capped at 4 m + 24 (not 3 n): a cloud whose particles all neighbour each
    // other (n in the hundreds) then costs O(m) passes, not O(n).
    for _outer in 0..(3 * n).min(4 * m + 24) {
        // gradient of the objective: c - Q w
        let grad: Vec<f64> = (0..n)
            .map(|i| c[i] - (0..n).map(|j| q[i * n + j] * w[j]).sum::<f64>())
            .collect();
        let scale = grad.iter().fold(0.0f64, |s, g| s.max(g.abs())).max(1e-300);
        let Some(t) = (0..n)
            .filter(|&i| !passive[i] && grad[i] > 1e-12 * scale)
            .max_by(|&x, &y| grad[x].total_cmp(&grad[y]))
        else {
            break;
        };
        passive[t] = true;
        for _inner in 0..3 * n {
            solve_passive(&q, &c, n, &passive, &mut z);
            if (0..n).all(|i| !passive[i] || z[i] > 0.0) {
                w.copy_from_slice(&z);
                break;
            }
            // step back to the boundary of the feasible set
            let mut alpha = 1.0f64;
            for i in 0..n {
                if passive[i] && z[i] <= 0.0 {
                    alpha = alpha.min(w[i] / (w[i] - z[i]));
                }
            }
            for i in 0..n {
                w[i] += alpha * (z[i] - w[i]);
                if passive[i] && w[i] <= 1e-300 {
                    passive[i] = false;
                    w[i] = 0.0;
                }
            }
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

/// Solve Q_PP z_P = c_P by Cholesky; z = 0 off the passive set.
fn solve_passive(q: &[f64], c: &[f64], n: usize, passive: &[bool], z: &mut [f64]) {
    let idx: Vec<usize> = (0..n).filter(|&i| passive[i]).collect();
    let k = idx.len();
    let mut l = vec![0.0; k * k];
    for a in 0..k {
        for b in 0..=a {
            let mut s = q[idx[a] * n + idx[b]];
            for p in 0..b {
                s -= l[a * k + p] * l[b * k + p];
            }
            l[a * k + b] = if a == b {
                s.max(1e-300).sqrt()
            } else {
                s / l[b * k + b]
            };
        }
    }
    let mut y = vec![0.0; k];
    for a in 0..k {
        let mut s = c[idx[a]];
        for p in 0..a {
            s -= l[a * k + p] * y[p];
        }
        y[a] = s / l[a * k + a];
    }
    for a in (0..k).rev() {
        let mut s = y[a];
        for p in a + 1..k {
            s -= l[p * k + a] * y[p];
        }
        y[a] = s / l[a * k + a];
    }
    z.fill(0.0);
    for (a, &i) in idx.iter().enumerate() {
        z[i] = y[a];
    }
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
}
