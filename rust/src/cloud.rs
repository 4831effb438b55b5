//! A particle cloud: positions, smoothing lengths and volumes, validated once
//! at the boundary so the numerics can assume finite, positive data.
//!
//! Units are the caller's (SI in the product): positions and h in metres,
//! volumes in m^D. Nothing here rescales; MSPH systems are made
//! dimensionless per particle in [`crate::moments`].

use rayon::prelude::*;

use crate::error::{CoreError, Result};
use crate::kernel::{Kernel, SUPPORT};
use crate::lane::Lane;
use crate::neighbours::NeighbourList;

/// Largest accepted |coordinate| and smoothing length: their squares and
/// cubes (kernel normalisations, volumes) stay finite.
pub const MAX_MAGNITUDE: f64 = 1e100;
/// Smallest accepted smoothing length.
pub const MIN_MAGNITUDE: f64 = 1e-100;

/// Below this many values the validation passes and copies of the build run
/// on the calling thread: on a small cloud a parallel call costs more than it
/// saves (the results are the same either way).
pub(crate) const PARALLEL_MIN: usize = 1 << 15;

/// `(0..n).map(f).collect()`, in parallel for `n >= PARALLEL_MIN`: the same
/// values either way (each element depends on its index alone).
pub(crate) fn collect_indexed<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync + Send) -> Vec<T> {
    if n < PARALLEL_MIN {
        (0..n).map(f).collect()
    } else {
        (0..n).into_par_iter().map(f).collect()
    }
}

/// The index of the first value for which `bad` holds, in order, whatever
/// the thread count (so an error names the same entry on any machine).
/// A large input is scanned in parallel for any bad value, and only then
/// (an error) searched in order: rayon's `position_first` tracks indices
/// and was 7x slower than a serial scan on one thread, 4x on two.
pub(crate) fn first_index(v: &[f64], bad: impl Fn(f64) -> bool + Sync) -> Option<usize> {
    if v.len() >= PARALLEL_MIN && !v.par_iter().any(|&x| bad(x)) {
        return None;
    }
    v.iter().position(|&x| bad(x))
}

/// Below this many values [`copy_in_parts`] copies on the calling thread
/// (8 MB: starting a thread costs about as much as copying ~1 MB).
const COPY_PARALLEL_MIN: usize = 1 << 20;

/// A copy of `src`, made in `parts` parts on as many threads when it is
/// large: for a caller that must not wait for the rayon pool. The Python
/// binding copies a caller's array with the GIL held (no Python thread may
/// change it while it is read), so on scoped OS threads: the kept pool may
/// be busy with another Python thread's build, and waiting for it would
/// hold the GIL all that time. A 1e7-point 2D cloud's 160 MB
/// took ~0.08 s on one thread, all of it serial in a two-thread build. A
/// part whose thread cannot be started is copied on this one. At most one
/// part per core (a pool may have been asked for more threads than cores).
pub fn copy_in_parts(src: &[f64], parts: usize) -> Vec<f64> {
    if parts < 2 || src.len() < COPY_PARALLEL_MIN {
        return src.to_vec();
    }
    // (asked only here: it reads the process's CPU affinity and cgroup
    // quota, tens of microseconds, as much as a small problem's whole copy)
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let parts = parts.min(cores);
    if parts < 2 {
        return src.to_vec();
    }
    // zeroed by calloc: the pages are faulted in by the threads that write them
    let mut out = vec![0.0; src.len()];
    let size = src.len().div_ceil(parts);
    let unstarted: Vec<usize> = std::thread::scope(|s| {
        let mut pieces = out.chunks_mut(size).zip(src.chunks(size)).enumerate();
        let first = pieces.next();
        let unstarted = pieces
            .filter_map(|(k, (dst, from))| {
                std::thread::Builder::new()
                    .spawn_scoped(s, move || dst.copy_from_slice(from))
                    .err()
                    .map(|_| k)
            })
            .collect();
        if let Some((_, (dst, from))) = first {
            dst.copy_from_slice(from);
        }
        unstarted
    });
    for k in unstarted {
        let end = ((k + 1) * size).min(src.len());
        out[k * size..end].copy_from_slice(&src[k * size..end]);
    }
    out
}

/// Flat row-major coordinates (N x D) for [`Cloud::from_coordinates`]:
/// borrowed, and copied into the cloud, or owned, and moved into it (a
/// binding that has already copied a caller's array saves a second copy:
/// 160 MB at 1e7 points in 2D).
#[derive(Debug, Clone, PartialEq)]
pub enum Coordinates<'a> {
    Borrowed(&'a [f64]),
    Owned(Vec<f64>),
}

impl Coordinates<'_> {
    /// The coordinates, x_0, y_0, x_1, ...
    pub fn as_slice(&self) -> &[f64] {
        match self {
            Self::Borrowed(s) => s,
            Self::Owned(v) => v,
        }
    }
}

/// Particles in D dimensions with their smoothing lengths h (one per particle).
#[derive(Debug, Clone, PartialEq)]
pub struct Cloud<const D: usize> {
    /// positions x_i
    pub points: Vec<[f64; D]>,
    /// smoothing length h_i > 0; the kernel support is 2 h_i
    pub h: Vec<f64>,
}

impl<const D: usize> Cloud<D> {
    /// Validate flat row-major `points` (N x D) and `h` (length 1, broadcast,
    /// or N); the points are copied into the cloud.
    pub fn from_flat(points: &[f64], h: &[f64]) -> Result<Self> {
        Self::from_coordinates(Coordinates::Borrowed(points), h)
    }

    /// [`Cloud::from_flat`] on borrowed or owned coordinates: owned ones become
    /// the cloud's points without a copy (the same checks and errors).
    pub fn from_coordinates(points: Coordinates<'_>, h: &[f64]) -> Result<Self> {
        let flat = points.as_slice();
        if flat.is_empty() {
            return Err(CoreError::input("points", "the particle set is empty"));
        }
        if !flat.len().is_multiple_of(D) {
            return Err(CoreError::input(
                "points",
                format!(
                    "{} coordinates is not a multiple of the dimension {D}",
                    flat.len()
                ),
            ));
        }
        // the first bad coordinate in row-major order, whatever the thread count
        if let Some(pos) = first_index(flat, |v| !v.is_finite() || v.abs() > MAX_MAGNITUDE) {
            let (i, k, v) = (pos / D, pos % D, flat[pos]);
            let why = if !v.is_finite() {
                format!("coordinate is {v}; positions must be finite")
            } else {
                format!("coordinate is {v}; |x| above {MAX_MAGNITUDE:e} cannot be squared safely (rescale)")
            };
            return Err(CoreError::input(format!("points[{i}, {k}]"), why));
        }
        let n = flat.len() / D;
        let copy = |flat: &[f64]| -> Vec<[f64; D]> {
            collect_indexed(n, |i| {
                let mut p = [0.0; D];
                p.copy_from_slice(&flat[D * i..D * (i + 1)]);
                p
            })
        };
        let pts = match points {
            Coordinates::Borrowed(flat) => copy(flat),
            // the same bytes: N x D f64 are N [f64; D] (a capacity that is
            // not a whole number of points is copied instead)
            Coordinates::Owned(v) => {
                bytemuck::allocation::try_cast_vec(v).unwrap_or_else(|(_, v)| copy(&v))
            }
        };
        let given = h.len();
        let h = broadcast_positive("h", h, n)?;
        if let Some(i) = first_index(&h, |x| !(MIN_MAGNITUDE..=MAX_MAGNITUDE).contains(&x)) {
            let name = if given == 1 {
                "h".to_string()
            } else {
                format!("h[{i}]")
            };
            return Err(CoreError::input(
                name,
                format!(
                    "value is {:e}; smoothing lengths must lie in [{MIN_MAGNITUDE:e}, {MAX_MAGNITUDE:e}] \
                     (h^3 must not overflow or underflow; rescale)",
                    h[i]
                ),
            ));
        }
        Ok(Self { points: pts, h })
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the cloud has no particles (never after validation).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Kernel support radius 2 h_i of every particle.
    pub fn support_radii(&self) -> Vec<f64> {
        collect_indexed(self.h.len(), |i| SUPPORT * self.h[i])
    }

    /// The neighbour list of the cloud: j with |x_j - x_i| <= 2 h_i, i included.
    pub fn neighbours(&self) -> Result<NeighbourList> {
        NeighbourList::build(&self.points, &self.support_radii())
    }

    /// Volume estimate V_i = 1 / sum_j W(x_j - x_i, h_i) (the particle number
    /// density's inverse), in m^D.
    pub fn estimate_volumes(&self, kernel: &Kernel, nbrs: &NeighbourList) -> Vec<f64> {
        let n = self.len();
        let mut out = vec![0.0; n];
        out.par_chunks_mut(VOLUME_CHUNK)
            .enumerate()
            .for_each(|(c, chunk)| {
                #[cfg(target_arch = "x86_64")]
                if crate::operators::widest_registers() {
                    // SAFETY: the CPU has AVX-512F (checked just above)
                    return unsafe { self.volumes_avx512(kernel, nbrs, c * VOLUME_CHUNK, chunk) };
                }
                #[cfg(target_arch = "x86_64")]
                if crate::operators::wide_registers() {
                    // SAFETY: the CPU has AVX2 (checked just above)
                    return unsafe { self.volumes_avx2(kernel, nbrs, c * VOLUME_CHUNK, chunk) };
                }
                self.volumes_into::<crate::lane::Portable<4>, 4>(
                    kernel,
                    nbrs,
                    c * VOLUME_CHUNK,
                    chunk,
                )
            });
        out
    }

    /// [`Cloud::volumes_into`] compiled for AVX2, four particles per register
    /// (the same bits).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn volumes_avx2(
        &self,
        kernel: &Kernel,
        nbrs: &NeighbourList,
        first: usize,
        out: &mut [f64],
    ) {
        self.volumes_into::<crate::lane::Avx, 4>(kernel, nbrs, first, out)
    }

    /// [`Cloud::volumes_into`] compiled for AVX-512F, eight particles per
    /// register (the same bits).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn volumes_avx512(
        &self,
        kernel: &Kernel,
        nbrs: &NeighbourList,
        first: usize,
        out: &mut [f64],
    ) {
        self.volumes_into::<crate::lane::Avx512, 8>(kernel, nbrs, first, out)
    }

    /// Volumes of particles `first..first + out.len()`, `W` at a time in the
    /// lanes of `L`: lane l sums the kernel over its particle's neighbours in
    /// their order (a lane past its last neighbour adds W = 0 exactly).
    #[inline(always)]
    fn volumes_into<L: Lane<W>, const W: usize>(
        &self,
        kernel: &Kernel,
        nbrs: &NeighbourList,
        first: usize,
        out: &mut [f64],
    ) {
        for (g, group) in out.chunks_mut(W).enumerate() {
            let i0 = first + W * g;
            let used = group.len();
            let mut lists: [&[u32]; W] = [&[]; W];
            let mut xi = [[0.0; D]; W];
            let mut hi = [1.0; W];
            for l in 0..used {
                lists[l] = nbrs.of(i0 + l);
                xi[l] = self.points[i0 + l];
                hi[l] = self.h[i0 + l];
            }
            let longest = lists.iter().map(|n| n.len()).max().unwrap_or(0);
            let mut sum = L::splat(0.0);
            for t in 0..longest {
                let mut q2 = [f64::INFINITY; W];
                for l in 0..W {
                    if let Some(&j) = lists[l].get(t) {
                        let xj = &self.points[j as usize];
                        let mut s = 0.0;
                        for a in 0..D {
                            let d = (xj[a] - xi[l][a]) / hi[l];
                            s += d * d;
                        }
                        q2[l] = s;
                    }
                }
                sum = sum.add(kernel.radial_q2_lanes(L::from_array(q2)).0);
            }
            // sum > 0: i itself contributes f(0) > 0
            let sum = sum.to_array();
            for (l, v) in group.iter_mut().enumerate() {
                *v = hi[l].powi(D as i32) / (kernel.sigma() * sum[l]);
            }
        }
    }
}

/// Particles per parallel work item of the volume estimate.
const VOLUME_CHUNK: usize = 1024;

/// Validate a positive, finite per-particle array given as one value or N values.
pub fn broadcast_positive(field: &str, v: &[f64], n: usize) -> Result<Vec<f64>> {
    broadcast(field, v, n, true)
}

/// Validate a per-particle array given as one value or N values: finite, and
/// positive (`strict`) or non-negative. The error names `field[i]` (or
/// `field` for a single broadcast value).
pub fn broadcast(field: &str, v: &[f64], n: usize, strict: bool) -> Result<Vec<f64>> {
    if v.len() != 1 && v.len() != n {
        return Err(CoreError::input(
            field,
            format!(
                "expected 1 or {n} values (one per particle), got {}",
                v.len()
            ),
        ));
    }
    // the values given are checked (one broadcast value once), then copied
    let bad = |x: f64| !(x.is_finite() && if strict { x > 0.0 } else { x >= 0.0 });
    if let Some(i) = first_index(v, bad) {
        let name = if v.len() == 1 {
            field.to_string()
        } else {
            format!("{field}[{i}]")
        };
        let rule = if strict { "positive" } else { "non-negative" };
        return Err(CoreError::input(
            name,
            format!("value is {}; it must be {rule} and finite", v[i]),
        ));
    }
    Ok(collect_indexed(
        n,
        |i| if v.len() == 1 { v[0] } else { v[i] },
    ))
}

/// Validate a finite per-particle field of length n.
pub fn check_field(field: &str, v: &[f64], n: usize) -> Result<()> {
    if v.len() != n {
        return Err(CoreError::input(
            field,
            format!("expected {n} values (one per particle), got {}", v.len()),
        ));
    }
    if let Some(i) = first_index(v, |x| !x.is_finite()) {
        return Err(CoreError::input(
            format!("{field}[{i}]"),
            format!("value is {}; it must be finite", v[i]),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{broadcast, copy_in_parts, Cloud, Coordinates, COPY_PARALLEL_MIN, PARALLEL_MIN};
    use crate::kernel::{Kernel, KernelKind};

    /// Above the serial threshold, validation still names the first bad entry
    /// in order (coordinates row-major, then h), on any thread count.
    #[test]
    fn large_clouds_name_their_first_bad_entry() {
        let n = 2 * PARALLEL_MIN + 5;
        let good: Vec<f64> = (0..2 * n).map(|k| k as f64 * 1e-3).collect();
        let mut pts = good.clone();
        pts[2 * 40_001 + 1] = f64::NAN;
        pts[2 * 50_000] = 1e200; // later: not the one named
        let message = |r: crate::error::Result<Cloud<2>>| r.unwrap_err().to_string();
        for threads in [1, 3] {
            crate::sparse::on_threads(threads, || {
                let e = message(Cloud::<2>::from_flat(&pts, &[0.1]));
                assert!(e.contains("points[40001, 1]") && e.contains("NaN"), "{e}");
                let mut far = good.clone();
                far[2 * 60_000] = -1e200;
                let e = message(Cloud::<2>::from_flat(&far, &[0.1]));
                assert!(
                    e.contains("points[60000, 0]") && e.contains("rescale"),
                    "{e}"
                );
                let mut h = vec![0.1; n];
                h[33_333] = 0.0;
                h[44_444] = f64::INFINITY;
                let e = message(Cloud::<2>::from_flat(&good, &h));
                assert!(e.contains("h[33333]"), "{e}");
                h[33_333] = 1e-200; // positive: past the broadcast check, out of range
                h[44_444] = 1e200; // out of range, later
                let e = message(Cloud::<2>::from_flat(&good, &h));
                assert!(
                    e.contains("h[33333]") && e.contains("smoothing lengths"),
                    "{e}"
                );
                let e = message(Cloud::<2>::from_flat(&good, &[-1.0]));
                assert!(e.starts_with("h: value is -1;"), "{e}");
                let cloud = Cloud::<2>::from_flat(&good, &[0.25]).unwrap();
                assert_eq!(cloud.len(), n);
                assert!(cloud
                    .points
                    .iter()
                    .enumerate()
                    .all(|(i, p)| p[0] == good[2 * i] && p[1] == good[2 * i + 1]));
                assert!(cloud.h.iter().all(|&x| x == 0.25));
                let v: Vec<f64> = (0..n).map(|i| i as f64).collect();
                assert_eq!(broadcast("v", &v, n, false).unwrap(), v);
                let e = broadcast("v", &v, n, true).unwrap_err().to_string();
                assert!(e.contains("v[0]") && e.contains("positive"), "{e}");
            });
        }
    }

    /// Owned coordinates give the cloud of borrowed ones, moved in without a
    /// copy when their capacity is a whole number of points (copied when it
    /// is not), and the same errors.
    #[test]
    fn owned_coordinates_give_the_cloud_of_borrowed_ones() {
        for n in [7, 2 * PARALLEL_MIN + 3] {
            let flat: Vec<f64> = (0..3 * n).map(|k| (k as f64).sin()).collect();
            let h = [0.5];
            let borrowed = Cloud::<3>::from_flat(&flat, &h).unwrap();
            let owned = flat.clone();
            let at = owned.as_ptr() as usize;
            let moved = Cloud::<3>::from_coordinates(Coordinates::Owned(owned), &h).unwrap();
            assert_eq!(moved, borrowed);
            assert_eq!(moved.points.as_ptr() as usize, at, "moved, not copied");
            let mut odd = Vec::with_capacity(3 * n + 1); // not whole points
            odd.extend_from_slice(&flat);
            let copied = Cloud::<3>::from_coordinates(Coordinates::Owned(odd), &h).unwrap();
            assert_eq!(copied, borrowed);
            let mut bad = flat.clone();
            bad[3 * (n / 2) + 2] = f64::INFINITY;
            let owned_err = Cloud::<3>::from_coordinates(Coordinates::Owned(bad.clone()), &h);
            assert_eq!(owned_err, Cloud::<3>::from_flat(&bad, &h));
            let e = owned_err.unwrap_err().to_string();
            assert!(e.contains(&format!("points[{}, 2]", n / 2)), "{e}");
            let short = Coordinates::Owned(flat[..3 * n - 1].to_vec());
            let e = Cloud::<3>::from_coordinates(short, &h)
                .unwrap_err()
                .to_string();
            assert!(e.contains("not a multiple of the dimension 3"), "{e}");
        }
        let e = Cloud::<2>::from_coordinates(Coordinates::Owned(Vec::new()), &[1.0]);
        assert!(e.unwrap_err().to_string().contains("empty"));
    }

    /// The copy in parts is the input, for any number of parts, on both
    /// sides of its serial threshold and for lengths that do not split evenly.
    #[test]
    fn copies_in_parts_are_exact() {
        for n in [0, 5, COPY_PARALLEL_MIN - 1, COPY_PARALLEL_MIN + 3] {
            let src: Vec<f64> = (0..n).map(|k| k as f64 * 0.5 - 7.0).collect();
            for parts in [0, 1, 2, 3, 7] {
                assert_eq!(copy_in_parts(&src, parts), src, "n = {n}, parts = {parts}");
            }
        }
    }

    /// The volumes, four particles per lane set, have the bits of the plain
    /// per-particle sum `V_i = h^D / (sigma sum_j f(|x_j - x_i|^2 / h^2))` in
    /// neighbour order, on both code paths, for every kernel.
    #[test]
    fn lane_volumes_have_the_bits_of_the_plain_sum() {
        let mut r = crate::testing::uniform(11);
        let n = 1001; // not a multiple of 4: a partial lane group
        let flat: Vec<f64> = (0..2 * n).map(|_| r()).collect();
        let h: Vec<f64> = (0..n).map(|_| 0.03 + 0.04 * r()).collect();
        let cloud = Cloud::<2>::from_flat(&flat, &h).unwrap();
        let nbrs = cloud.neighbours().unwrap();
        for kind in [
            KernelKind::RevisedGaussian,
            KernelKind::CubicSpline,
            KernelKind::WendlandC2,
        ] {
            let kernel = Kernel::new(kind, 2).unwrap();
            let want: Vec<f64> = (0..n)
                .map(|i| {
                    let (xi, hi) = (cloud.points[i], cloud.h[i]);
                    let mut sum = 0.0;
                    for &j in nbrs.of(i) {
                        let xj = cloud.points[j as usize];
                        let q2 = ((xj[0] - xi[0]) / hi).powi(2) + ((xj[1] - xi[1]) / hi).powi(2);
                        sum += kernel.radial_q2(q2).0;
                    }
                    hi.powi(2) / (kernel.sigma() * sum)
                })
                .collect();
            let mut portable = vec![0.0; n];
            cloud.volumes_into::<crate::lane::Portable<4>, 4>(&kernel, &nbrs, 0, &mut portable);
            let same = |a: &[f64]| a.iter().zip(&want).all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same(&portable), "{kind:?}: portable lanes differ");
            assert!(
                same(&cloud.estimate_volumes(&kernel, &nbrs)),
                "{kind:?}: estimate_volumes differs"
            );
        }
    }
}
