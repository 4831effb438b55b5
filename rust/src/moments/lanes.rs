//! The moment systems of four (or eight) particles at once, one particle per SIMD lane.
//!
//! [`super::solve`] assembles and inverts one particle's M x M system; its
//! cost is mostly latency (the pivot search and the divide of each
//! Gauss-Jordan step wait on the one before) and shuffles (a 6-slot row does
//! not fill vector registers evenly). Here every quantity is a `[f64; W]`
//! (a [`crate::lane::Lane`]) holding the same quantity of W particles, so
//! each arithmetic operation is one instruction on AVX2 (W = 4) or AVX-512
//! (W = 8), and the W inversions overlap.
//!
//! The arithmetic per lane is exactly that of [`super::solve`], operation by
//! operation and in the same order (Rust neither fuses nor reorders
//! floating-point operations), so every lane returns the bits the one-particle
//! solve returns; the tests check this on random clouds. A lane whose
//! particle has fewer neighbours than another's is padded with zero-volume
//! offsets `s = 0`, whose terms are exactly zero and leave its sums unchanged;
//! pivoting is per lane, by selects, so no lane's choice affects another.

use super::{Failure, Neighbourhood};
use crate::kernel::Kernel;
use crate::lane::Lane;

/// Particles per group on the portable and AVX2 paths (the AVX-512 path
/// takes eight).
pub const LANES: usize = 4;

/// What [`solve`] returns for one lane (as [`super::solve`] does).
pub type Solved<const M: usize> = std::result::Result<(f64, [[f64; M]; M]), (Failure, f64)>;

/// The `psi_k(s_j) Vt_j` of a group, lane-major: `psi[t][k][l]` is test
/// function k at lane l's t-th neighbour (zero past its last one), so a
/// group's stencils are combined in lanes too ([`combine`]).
pub struct LaneScratch<const M: usize, const W: usize> {
    /// the group's slots (`len()`: its longest neighbour list), in a buffer
    /// kept from group to group (only grown, never zeroed: the solve writes
    /// every slot it reports)
    buffer: Vec<[[f64; W]; M]>,
    len: usize,
}

impl<const M: usize, const W: usize> Default for LaneScratch<M, W> {
    fn default() -> Self {
        Self {
            buffer: Vec::new(),
            len: 0,
        }
    }
}

impl<const M: usize, const W: usize> LaneScratch<M, W> {
    /// The group's psi, slot by slot.
    #[inline(always)]
    pub fn psi(&self) -> &[[[f64; W]; M]] {
        &self.buffer[..self.len]
    }

    /// Lane l's psi at its t-th neighbour.
    #[inline(always)]
    pub fn at(&self, t: usize, l: usize) -> [f64; M] {
        std::array::from_fn(|k| self.psi()[t][k][l])
    }

    /// Room for `len` slots, their old contents left (to be overwritten).
    #[inline(always)]
    fn reset(&mut self, len: usize) -> &mut [[[f64; W]; M]] {
        if self.buffer.len() < len {
            self.buffer.resize(len, [[0.0; W]; M]);
        }
        self.len = len;
        &mut self.buffer[..len]
    }
}

/// `out[t][l] = sum_k c[k][l] psi[t][k][l]` for every neighbour slot t of the
/// group, through `emit(t, values)`: the stencil of one combination of
/// inverse rows per lane (the Laplacian's, or one derivative's), with the
/// bits of [`super::combined_into`] (products summed in k order; the sum
/// starts from the first product, which is -0.0 + it exactly).
#[inline(always)]
pub fn combine<L: Lane<W>, const W: usize, const M: usize>(
    c: &[[f64; W]; M],
    scratch: &LaneScratch<M, W>,
    mut emit: impl FnMut(usize, [f64; W]),
) {
    let c: [L; M] = std::array::from_fn(|k| L::from_array(c[k]));
    for (t, psi) in scratch.psi().iter().enumerate() {
        let mut acc = c[0].mul(L::from_array(psi[0]));
        for k in 1..M {
            acc = acc.add(c[k].mul(L::from_array(psi[k])));
        }
        emit(t, acc.to_array());
    }
}

/// Solve up to `W` particles' order-M systems (`nbs.len()` <= W) in the
/// lanes of `L` ([`crate::lane::Portable`] anywhere, `Avx`
/// (W = 4) and `Avx512` (W = 8) only on a CPU with AVX2 /
/// AVX-512F, from code compiled for it). For each particle,
/// the result [`super::solve`] would return, with its `psi_k(s_j) Vt_j` left
/// in `scratch` (lane-major).
#[inline(always)]
pub fn solve<L: Lane<W>, const W: usize, const D: usize, const M: usize>(
    kernel: &Kernel,
    nbs: &[Neighbourhood<'_, D>],
    max_condition: f64,
    scratch: &mut LaneScratch<M, W>,
) -> [Solved<M>; W] {
    debug_assert!(nbs.len() <= W && !nbs.is_empty());
    let used = nbs.len();
    // per-lane constants; unused lanes copy the last particle's and have no neighbours
    let mut xi = [[0.0; W]; D];
    let mut inv_h = [1.0; W];
    let mut vol_scale = [1.0; W];
    for l in 0..W {
        let nb = &nbs[l.min(used - 1)];
        for a in 0..D {
            xi[a][l] = nb.xi[a];
        }
        inv_h[l] = 1.0 / nb.h;
        vol_scale[l] = inv_h[l].powi(D as i32);
    }
    let lanes: [&[u32]; W] =
        std::array::from_fn(|l| if l < used { nbs[l].neighbours } else { &[] });
    let count = lanes.map(<[u32]>::len);
    let longest = count.iter().copied().max().unwrap_or(0);
    let psi_out = scratch.reset(longest);
    let points = nbs[0].points;
    let volumes = nbs[0].volumes;
    let zero = L::splat(0.0);
    let mut b = [[zero; M]; M];
    for t in 0..longest {
        // gather each lane's t-th neighbour: offset (units of h) and scaled
        // volume; a lane with fewer neighbours gets s = 0, v = 0 (zero terms)
        let mut s = [[0.0; W]; D];
        let mut v = [0.0; W];
        for l in 0..W {
            if let Some(&j) = lanes[l].get(t) {
                let xj = &points[j as usize];
                for a in 0..D {
                    s[a][l] = (xj[a] - xi[a][l]) * inv_h[l];
                }
                v[l] = volumes[j as usize] * vol_scale[l];
            }
        }
        let mut s_l = [zero; D];
        for (x, y) in s_l.iter_mut().zip(s) {
            *x = L::from_array(y);
        }
        let s = s_l;
        let v = L::from_array(v);
        let mut q2 = zero;
        for sa in &s {
            q2 = q2.add(sa.mul(*sa));
        }
        let (f, g, dq) = kernel.radial_q2_lanes(q2);
        let mut psi = test_functions::<L, W, D, M>(f, g, dq, &s);
        for p in psi.iter_mut() {
            *p = p.mul(v);
        }
        let phi = monomials::<L, W, D, M>(&s);
        for (row, p) in b.iter_mut().zip(&psi) {
            for (bkl, fl) in row.iter_mut().zip(&phi) {
                *bkl = bkl.add(p.mul(*fl));
            }
        }
        for (x, y) in psi_out[t].iter_mut().zip(psi) {
            *x = y.to_array();
        }
    }
    let norm_b = norm_1(&b).to_array();
    let regular = invert(&mut b).to_array();
    let norm_inv = norm_1(&b).to_array();
    let mut inv_lanes = [[[0.0; W]; M]; M];
    for (x, y) in inv_lanes.iter_mut().zip(&b) {
        for (xx, yy) in x.iter_mut().zip(y) {
            *xx = yy.to_array();
        }
    }
    std::array::from_fn(|l| {
        if count[l] < M {
            return Err((Failure::TooFewNeighbours, f64::INFINITY));
        }
        if regular[l].to_bits() != 0 {
            return Err((Failure::Singular, f64::INFINITY));
        }
        let cond = norm_b[l] * norm_inv[l];
        if !(cond.is_finite() && cond <= max_condition) {
            return Err((Failure::IllConditioned, cond));
        }
        let mut inv = [[0.0; M]; M];
        for (m, row) in inv.iter_mut().enumerate() {
            let scale = match m {
                0 => 1.0,
                m if m <= D => inv_h[l],
                _ => inv_h[l] * inv_h[l],
            };
            for (x, y) in row.iter_mut().zip(&inv_lanes[m]) {
                *x = y[l] * scale;
            }
        }
        Ok((cond, inv))
    })
}

/// [`super::monomials`], lane-wise.
#[inline(always)]
fn monomials<L: Lane<W>, const W: usize, const D: usize, const M: usize>(s: &[L; D]) -> [L; M] {
    let mut phi = [L::splat(0.0); M];
    phi[0] = L::splat(1.0);
    phi[1..=D].copy_from_slice(s);
    if M > 1 + D {
        let mut k = 1 + 2 * D;
        for a in 0..D {
            phi[1 + D + a] = L::splat(0.5).mul(s[a]).mul(s[a]);
            for b in a + 1..D {
                phi[k] = s[a].mul(s[b]);
                k += 1;
            }
        }
    }
    phi
}

/// [`super::test_functions`], lane-wise.
#[inline(always)]
fn test_functions<L: Lane<W>, const W: usize, const D: usize, const M: usize>(
    f: L,
    g: L,
    dq: L,
    s: &[L; D],
) -> [L; M] {
    let mut psi = [L::splat(0.0); M];
    psi[0] = f;
    for a in 0..D {
        psi[1 + a] = g.mul(s[a]);
    }
    if M > 1 + D {
        let mut k = 1 + 2 * D;
        for a in 0..D {
            psi[1 + D + a] = g.add(dq.mul(s[a]).mul(s[a]));
            for b in a + 1..D {
                psi[k] = dq.mul(s[a]).mul(s[b]);
                k += 1;
            }
        }
    }
    psi
}

/// [`super::norm_1`], lane-wise (NaN propagates).
#[inline(always)]
fn norm_1<L: Lane<W>, const W: usize, const M: usize>(a: &[[L; M]; M]) -> L {
    let mut best = L::splat(0.0);
    let mut nan = L::splat(0.0);
    for col in 0..M {
        let mut s = L::splat(0.0);
        for row in a {
            s = s.add(row[col].abs());
        }
        nan = nan.or(s.is_nan());
        best = best.max(s);
    }
    L::select(nan, L::splat(f64::NAN), best)
}

/// [`super::invert`] (Gauss-Jordan, partial row pivoting) of each lane's
/// matrix in place. Returns a mask: set for a lane whose pivot was exactly
/// zero or not finite (its matrix is then garbage, where the scalar version
/// returns None).
#[inline(always)]
fn invert<L: Lane<W>, const W: usize, const M: usize>(a: &mut [[L; M]; M]) -> L {
    let mut bad = L::splat(0.0);
    let mut perm = [L::splat(0.0); M];
    for k in 0..M {
        // the first largest |a[i][k]|, i >= k, per lane (row indices as f64)
        let mut p = L::splat(k as f64);
        let mut best = a[k][k].abs();
        for (i, row) in a.iter().enumerate().skip(k + 1) {
            let x = row[k].abs();
            let bigger = x.gt(best);
            best = L::select(bigger, x, best);
            p = L::select(bigger, L::splat(i as f64), p);
        }
        let singular = best
            .eq(L::splat(0.0))
            .or(best.eq(L::splat(f64::INFINITY)))
            .or(best.is_nan());
        bad = bad.or(singular);
        // swap rows k and p in each lane
        let (head, tail) = a.split_at_mut(k + 1);
        let rk = &mut head[k];
        for (off, ri) in tail.iter_mut().enumerate() {
            let hit = p.eq(L::splat((k + 1 + off) as f64));
            for (x, y) in rk.iter_mut().zip(ri.iter_mut()) {
                let (xo, yo) = (*x, *y);
                *x = L::select(hit, yo, xo);
                *y = L::select(hit, xo, yo);
            }
        }
        perm[k] = p;
        let piv = L::splat(1.0).div(a[k][k]);
        a[k][k] = L::splat(1.0);
        for x in a[k].iter_mut() {
            *x = x.mul(piv);
        }
        let pivot_row = a[k];
        for (i, row) in a.iter_mut().enumerate() {
            if i != k {
                let f = row[k];
                row[k] = L::splat(0.0);
                for (x, y) in row.iter_mut().zip(&pivot_row) {
                    *x = x.sub(f.mul(*y));
                }
            }
        }
    }
    // undo the row swaps as column swaps, last first
    for k in (0..M).rev() {
        for c in k + 1..M {
            let hit = perm[k].eq(L::splat(c as f64));
            for row in a.iter_mut() {
                let (xo, yo) = (row[k], row[c]);
                row[k] = L::select(hit, yo, xo);
                row[c] = L::select(hit, xo, yo);
            }
        }
    }
    bad
}

#[cfg(test)]
mod tests {
    use super::{solve, LaneScratch, Solved};
    use crate::cloud::Cloud;
    use crate::kernel::{Kernel, KernelKind};
    use crate::lane::{Lane, Portable};
    use crate::moments::{self, Neighbourhood, Scratch};

    fn same<const M: usize>(a: &Solved<M>, b: &Solved<M>) -> bool {
        match (a, b) {
            (Ok((ca, ia)), Ok((cb, ib))) => {
                ca.to_bits() == cb.to_bits()
                    && ia
                        .iter()
                        .flatten()
                        .zip(ib.iter().flatten())
                        .all(|(x, y)| x.to_bits() == y.to_bits())
            }
            (Err((fa, ca)), Err((fb, cb))) => {
                fa == fb && (ca.to_bits() == cb.to_bits() || (ca.is_nan() && cb.is_nan()))
            }
            _ => false,
        }
    }

    /// Every lane returns the one-particle solve's bits (and its psi), on
    /// jittered clouds with uneven neighbour counts, a few near-singular
    /// (collinear or clustered) particles, every kernel, 1-3 dimensions and
    /// both orders, for groups of 1 to 4 particles.
    fn check<L: Lane<W>, const W: usize, const D: usize, const M: usize>(
        seed: u64,
        kind: KernelKind,
        max_condition: f64,
    ) -> (usize, usize)
    where
        nalgebra::Const<M>: nalgebra::DimMin<nalgebra::Const<M>, Output = nalgebra::Const<M>>,
    {
        let mut r = crate::testing::uniform(seed);
        let n = 300;
        let mut flat = Vec::with_capacity(n * D);
        for i in 0..n {
            for a in 0..D {
                let x = match i % 37 {
                    0 => 0.5,           // a cluster of coincident-ish points
                    5 if a > 0 => 0.25, // collinear points
                    _ => r(),
                };
                flat.push(x + 1e-9 * r());
            }
        }
        let base = [0.05, 0.1, 0.22][D - 1];
        let h: Vec<f64> = (0..n).map(|_| base * (0.7 + 0.6 * r())).collect();
        let cloud = Cloud::<D>::from_flat(&flat, &h).unwrap();
        let kernel = Kernel::new(kind, D).unwrap();
        let nbrs = cloud.neighbours().unwrap();
        let vols = cloud.estimate_volumes(&kernel, &nbrs);
        let nb = |i: usize| Neighbourhood::of(&cloud, &nbrs, &vols, i);
        let mut lanes_scratch = LaneScratch::<M, W>::default();
        let mut one = Scratch::<M>::default();
        let (mut ok, mut failed) = (0, 0);
        let mut i = 0;
        let mut size = 1;
        while i + size <= n {
            let nbs: Vec<_> = (i..i + size).map(nb).collect();
            let got = solve::<L, W, D, M>(&kernel, &nbs, max_condition, &mut lanes_scratch);
            for l in 0..size {
                let want = moments::solve::<D, M>(&kernel, &nbs[l], max_condition, &mut one);
                assert!(
                    same(&got[l], &want),
                    "particle {} (lane {l}): {:?} vs {:?}",
                    i + l,
                    got[l].err(),
                    want.err()
                );
                if let Ok((_, inv)) = &want {
                    ok += 1;
                    // psi: the one-particle solve's bits, then (signed) zeros to
                    // the group's longest
                    let b = &one.psi;
                    assert!(lanes_scratch.psi().len() >= b.len());
                    for t in 0..lanes_scratch.psi().len() {
                        let a = lanes_scratch.at(t, l);
                        match b.get(t) {
                            Some(p) => {
                                assert!(a.iter().zip(p).all(|(x, y)| x.to_bits() == y.to_bits()))
                            }
                            None => assert!(a.iter().all(|&x| x == 0.0)),
                        }
                    }
                    // the lane combine has the bits of combined_into
                    let mut c = [[0.0; W]; M];
                    for k in 0..M {
                        c[k][l] = inv[M - 1][k];
                    }
                    let mut got_w = vec![0.0; lanes_scratch.psi().len()];
                    super::combine::<L, W, M>(&c, &lanes_scratch, |t, v| got_w[t] = v[l]);
                    let mut want_w = vec![0.0; b.len()];
                    moments::combined_into(&inv[M - 1], b, &mut want_w);
                    assert!(want_w
                        .iter()
                        .zip(&got_w)
                        .all(|(x, y)| x.to_bits() == y.to_bits()));
                } else {
                    failed += 1;
                }
            }
            i += size;
            size = size % W + 1;
        }
        (ok, failed)
    }

    fn every_kind_and_order<L: Lane<W>, const W: usize>() {
        for (seed, kind) in [
            (1, KernelKind::RevisedGaussian),
            (2, KernelKind::CubicSpline),
            (3, KernelKind::WendlandC2),
        ] {
            for cap in [1e12, 1e3] {
                let counts = [
                    check::<L, W, 1, 2>(seed, kind, cap),
                    check::<L, W, 1, 3>(seed, kind, cap),
                    check::<L, W, 2, 3>(seed, kind, cap),
                    check::<L, W, 2, 6>(seed, kind, cap),
                    check::<L, W, 3, 4>(seed, kind, cap),
                    check::<L, W, 3, 10>(seed, kind, cap),
                ];
                let ok: usize = counts.iter().map(|c| c.0).sum();
                let failed: usize = counts.iter().map(|c| c.1).sum();
                // both outcomes exercised: most solve; the tight cap rejects some
                assert!(ok > 1000, "{kind:?} cap {cap}: {ok} solved");
                assert!(
                    cap > 1e6 || failed > 10,
                    "{kind:?} cap {cap}: {failed} failed"
                );
            }
        }
    }

    #[test]
    fn every_lane_has_the_bits_of_the_one_particle_solve() {
        every_kind_and_order::<Portable<4>, 4>();
        every_kind_and_order::<Portable<8>, 8>();
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn every_avx_lane_has_the_bits_of_the_one_particle_solve() {
        if std::is_x86_feature_detected!("avx2") {
            every_kind_and_order::<crate::lane::Avx, 4>();
        } else {
            eprintln!("no AVX2 on this CPU: the Avx lanes are not run");
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn every_avx512_lane_has_the_bits_of_the_one_particle_solve() {
        if std::is_x86_feature_detected!("avx512f") {
            every_kind_and_order::<crate::lane::Avx512, 8>();
        } else {
            eprintln!("no AVX-512F on this CPU: the Avx512 lanes are not run");
        }
    }

    #[test]
    fn lanes_fail_like_the_one_particle_solve() {
        // too few neighbours and an exactly singular system (all neighbours on a line)
        let flat = [
            0.0, 0.0, 0.01, 0.0, 0.02, 0.0, 0.03, 0.0, 0.04, 0.0, 5.0, 5.0,
        ];
        let cloud = Cloud::<2>::from_flat(&flat, &[0.02]).unwrap();
        let kernel = Kernel::new(KernelKind::RevisedGaussian, 2).unwrap();
        let nbrs = cloud.neighbours().unwrap();
        let vols = cloud.estimate_volumes(&kernel, &nbrs);
        let nbs: Vec<_> = [0, 2, 5]
            .iter()
            .map(|&i| Neighbourhood::of(&cloud, &nbrs, &vols, i))
            .collect();
        let mut sc = LaneScratch::<6, 4>::default();
        let got = solve::<Portable<4>, 4, 2, 6>(&kernel, &nbs, 1e12, &mut sc);
        let mut one = Scratch::<6>::default();
        for l in 0..3 {
            let want = moments::solve::<2, 6>(&kernel, &nbs[l], 1e12, &mut one);
            assert!(want.is_err());
            assert!(
                same(&got[l], &want),
                "lane {l}: {:?} vs {:?}",
                got[l].err(),
                want.err()
            );
        }
    }
}
