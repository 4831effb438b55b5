//! Banded LU: a direct solver for the implicit heat steps of small clouds.
//!
//! Crank-Nicolson and backward Euler solve `(I - c A) x = rhs` with the same
//! matrix at every step of a run. On a cloud whose particles are numbered
//! row by row (a lattice) the matrix is banded, `kl` diagonals below and `ku`
//! above, and Gaussian elimination confined to the band costs `n kl ku` once;
//! every step is then two triangular sweeps, `2 n (kl + ku)`, instead of tens
//! of BiCGStab iterations. It is used only where that pays (see
//! [`worth_factoring`]) and only without pivoting, which is stable because the
//! caller checks strict row diagonal dominance first (Wilkinson: elimination
//! of a diagonally dominant matrix keeps every pivot dominant, growth <= 2).
//! Serial, so the same bits for any thread count.

/// Largest `n kl ku` (multiply-adds of the factorisation, ~10-30 ms here)
/// and band storage (`n (kl + ku + 1)` doubles, 64 MiB) worth factoring.
const MAX_WORK: f64 = 3e7;
const MAX_BYTES: f64 = 64.0 * 1024.0 * 1024.0;

/// Whether a band of `kl`, `ku` diagonals on `n` rows is small enough to
/// factor (a fixed rule of the size alone, so a run's path, and its bits, do
/// not depend on how its steps are split into calls).
pub fn worth_factoring(n: usize, kl: usize, ku: usize) -> bool {
    let (n, kl, ku) = (n as f64, kl as f64, ku as f64);
    n * kl.max(1.0) * ku.max(1.0) <= MAX_WORK && n * (kl + ku + 1.0) * 8.0 <= MAX_BYTES
}

/// An n x n band matrix factored in place as L U (unit lower L), row-major:
/// row i holds columns `i - kl ..= i + ku` at `data[i * width + (j + kl - i)]`.
#[derive(Debug, Clone)]
pub struct BandedLu {
    n: usize,
    kl: usize,
    ku: usize,
    data: Vec<f64>,
}

impl BandedLu {
    /// Factor the matrix whose row i has the entries `row(i)` (column, value;
    /// repeated columns add; every column within `kl` below / `ku` above i).
    /// `None` on a pivot that is not finite or is below 1e-14 of its row's
    /// largest entry (the caller falls back to an iterative solve).
    pub fn factor<I>(n: usize, kl: usize, ku: usize, row: impl Fn(usize) -> I) -> Option<Self>
    where
        I: Iterator<Item = (usize, f64)>,
    {
        let width = kl + ku + 1;
        let mut data = vec![0.0; n * width];
        for i in 0..n {
            for (j, v) in row(i) {
                if j + kl < i || j > i + ku {
                    return None; // outside the band the caller measured
                }
                data[i * width + (j + kl - i)] += v;
            }
        }
        if !eliminate(&mut data, n, kl, ku) {
            return None;
        }
        Some(Self { n, kl, ku, data })
    }

    /// The pivots `u_kk` of the factor, in order (for a symmetric matrix, all
    /// positive iff it is positive definite).
    pub fn pivots(&self) -> impl Iterator<Item = f64> + '_ {
        let w = self.kl + self.ku + 1;
        (0..self.n).map(move |k| self.data[k * w + self.kl])
    }

    /// Overwrite `b` (length n) with the solution of (L U) x = b.
    pub fn solve(&self, b: &mut [f64]) {
        let (n, kl, ku, w) = (self.n, self.kl, self.ku, self.kl + self.ku + 1);
        for i in 0..n {
            let first = i.saturating_sub(kl);
            let row = &self.data[i * w + (first + kl - i)..i * w + kl];
            let s: f64 = row.iter().zip(&b[first..i]).map(|(l, x)| l * x).sum();
            b[i] -= s;
        }
        for i in (0..n).rev() {
            let last = (i + ku).min(n - 1);
            let row = &self.data[i * w + kl + 1..i * w + kl + 1 + (last - i)];
            let s: f64 = row.iter().zip(&b[i + 1..=last]).map(|(u, x)| u * x).sum();
            b[i] = (b[i] - s) / self.data[i * w + kl];
        }
    }
}

/// Gaussian elimination in the band, in place (see [`BandedLu::factor`]);
/// false on a bad pivot. Compiled for AVX2 where the CPU has it: the row
/// updates are element-wise `a - l * b` (no fused multiply-add, no
/// reordering), so both paths give the same bits.
fn eliminate(data: &mut [f64], n: usize, kl: usize, ku: usize) -> bool {
    #[cfg(target_arch = "x86_64")]
    if crate::operators::wide_registers() {
        // SAFETY: the CPU has AVX2 (checked just above)
        return unsafe { eliminate_avx2(data, n, kl, ku) };
    }
    eliminate_in(data, n, kl, ku)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn eliminate_avx2(data: &mut [f64], n: usize, kl: usize, ku: usize) -> bool {
    eliminate_in(data, n, kl, ku)
}

#[inline(always)]
fn eliminate_in(data: &mut [f64], n: usize, kl: usize, ku: usize) -> bool {
    let width = kl + ku + 1;
    for k in 0..n {
        let pk = k * width + kl; // (k, k)
        let pivot = data[pk];
        let size = data[k * width..(k + 1) * width]
            .iter()
            .fold(0.0f64, |m, x| m.max(x.abs()));
        if !(pivot.is_finite() && pivot.abs() > 1e-14 * size) {
            return false;
        }
        let last = (k + ku).min(n - 1);
        for i in k + 1..=(k + kl).min(n - 1) {
            let ik = i * width + (k + kl - i);
            let l = data[ik] / pivot;
            data[ik] = l;
            if l == 0.0 {
                continue;
            }
            // row i, columns k+1..=last, minus l times row k's
            let ri = i * width + (k + 1 + kl - i);
            let rk = pk + 1;
            let len = last - k;
            let (head, tail) = data.split_at_mut(ri);
            for (a, b) in tail[..len].iter_mut().zip(&head[rk..rk + len]) {
                *a -= l * b;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random diagonally dominant band matrix: entries (i, j, v).
    fn matrix(n: usize, kl: usize, ku: usize, seed: u64) -> Vec<Vec<(usize, f64)>> {
        let mut state = seed;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        (0..n)
            .map(|i| {
                let mut row: Vec<(usize, f64)> = (i.saturating_sub(kl)..=(i + ku).min(n - 1))
                    .filter(|&j| j != i)
                    .map(|j| (j, next()))
                    .collect();
                let off: f64 = row.iter().map(|(_, v)| v.abs()).sum();
                row.push((i, 1.0 + off + next().abs()));
                row
            })
            .collect()
    }

    #[test]
    fn solves_band_systems_to_round_off() {
        for (n, kl, ku) in [(1, 0, 0), (7, 2, 3), (50, 5, 1), (200, 13, 13), (64, 0, 4)] {
            let a = matrix(n, kl, ku, 9 + n as u64);
            let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin() + 2.0).collect();
            let mut b: Vec<f64> = a
                .iter()
                .map(|row| row.iter().map(|&(j, v)| v * x[j]).sum())
                .collect();
            let lu = BandedLu::factor(n, kl, ku, |i| a[i].iter().copied()).unwrap();
            lu.solve(&mut b);
            let err = b
                .iter()
                .zip(&x)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0, f64::max);
            assert!(err < 1e-13, "n {n} kl {kl} ku {ku}: {err:e}");
        }
    }

    /// Plain elimination, entry by entry: the bits the sliced loops must keep.
    fn eliminate_plain(data: &mut [f64], n: usize, kl: usize, ku: usize) {
        let width = kl + ku + 1;
        for k in 0..n {
            let pk = k * width + kl;
            let last = (k + ku).min(n - 1);
            for i in k + 1..=(k + kl).min(n - 1) {
                let ik = i * width + (k + kl - i);
                let l = data[ik] / data[pk];
                data[ik] = l;
                for c in k + 1..=last {
                    let (a, b) = (i * width + (c + kl - i), k * width + (c + kl - k));
                    data[a] -= l * data[b];
                }
            }
        }
    }

    /// The elimination has the bits of the plain one (band shapes with zero
    /// multipliers, which it skips), and the AVX2 one those of the portable one.
    #[test]
    fn both_eliminations_give_the_same_bits() {
        for (n, kl, ku, seed) in [(40, 5, 3, 1), (90, 8, 11, 2), (64, 4, 0, 3), (30, 7, 7, 4)] {
            let a = matrix(n, kl, ku, seed);
            let width = kl + ku + 1;
            let mut data = vec![0.0; n * width];
            for (i, row) in a.iter().enumerate() {
                for &(j, v) in row {
                    // every third entry below the diagonal zero: skipped rows
                    let keep = !(j < i && (i + j) % 3 == 0);
                    data[i * width + (j + kl - i)] += if keep { v } else { 0.0 };
                }
            }
            let mut plain = data.clone();
            eliminate_plain(&mut plain, n, kl, ku);
            assert!(eliminate_in(&mut data, n, kl, ku));
            assert!(
                data.iter()
                    .zip(&plain)
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "{n} {kl} {ku}"
            );
        }
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            for (n, kl, ku) in [(7, 2, 3), (200, 13, 13), (300, 31, 29)] {
                let a = matrix(n, kl, ku, 3 + n as u64);
                let width = kl + ku + 1;
                let mut data = vec![0.0; n * width];
                for (i, row) in a.iter().enumerate() {
                    for &(j, v) in row {
                        data[i * width + (j + kl - i)] += v;
                    }
                }
                let mut wide = data.clone();
                assert!(eliminate_in(&mut data, n, kl, ku));
                // SAFETY: the CPU has AVX2 (checked above)
                assert!(unsafe { eliminate_avx2(&mut wide, n, kl, ku) });
                assert!(data
                    .iter()
                    .zip(&wide)
                    .all(|(a, b)| a.to_bits() == b.to_bits()));
            }
        } else {
            eprintln!("no AVX2 on this CPU: the AVX2 elimination is not run");
        }
    }

    #[test]
    fn refuses_what_it_cannot_factor() {
        // an entry outside the stated band
        assert!(
            BandedLu::factor(3, 0, 1, |i| [(i, 1.0), ((i + 2) % 3, 0.1)].into_iter()).is_none()
        );
        // a zero pivot: [[0, 1], [1, 0]] needs pivoting
        assert!(BandedLu::factor(2, 1, 1, |i| [(1 - i, 1.0)].into_iter()).is_none());
        assert!(BandedLu::factor(2, 1, 1, |i| [(i, f64::NAN)].into_iter()).is_none());
    }

    #[test]
    fn the_size_rule() {
        assert!(worth_factoring(1681, 84, 84));
        assert!(!worth_factoring(90_601, 602, 602));
        assert!(!worth_factoring(100_000_000, 0, 0)); // storage
    }
}
