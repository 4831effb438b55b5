//! A particle cloud: positions, smoothing lengths and volumes, validated once
//! at the boundary so the numerics can assume finite, positive data.
//!
//! Units are the caller's (SI in the product): positions and h in metres,
//! volumes in m^D. Nothing here rescales; MSPH systems are made
//! dimensionless per particle in [`crate::moments`].

use rayon::prelude::*;

use crate::error::{CoreError, Result};
use crate::kernel::{Kernel, SUPPORT};
use crate::neighbours::NeighbourList;

/// Largest accepted |coordinate| and smoothing length: their squares and
/// cubes (kernel normalisations, volumes) stay finite.
pub const MAX_MAGNITUDE: f64 = 1e100;
/// Smallest accepted smoothing length.
pub const MIN_MAGNITUDE: f64 = 1e-100;

/// Particles in D dimensions with their smoothing lengths h (one per particle).
#[derive(Debug, Clone, PartialEq)]
pub struct Cloud<const D: usize> {
    /// positions x_i
    pub points: Vec<[f64; D]>,
    /// smoothing length h_i > 0; the kernel support is 2 h_i
    pub h: Vec<f64>,
}

impl<const D: usize> Cloud<D> {
    /// Validate flat row-major `points` (N x D) and `h` (length 1, broadcast, or N).
    pub fn from_flat(points: &[f64], h: &[f64]) -> Result<Self> {
        if points.is_empty() {
            return Err(CoreError::input("points", "the particle set is empty"));
        }
        if points.len() % D != 0 {
            return Err(CoreError::input(
                "points",
                format!(
                    "{} coordinates is not a multiple of the dimension {D}",
                    points.len()
                ),
            ));
        }
        let n = points.len() / D;
        let mut pts = Vec::with_capacity(n);
        for (i, row) in points.chunks_exact(D).enumerate() {
            let mut p = [0.0; D];
            for (k, &v) in row.iter().enumerate() {
                if !v.is_finite() {
                    return Err(CoreError::input(
                        format!("points[{i}, {k}]"),
                        format!("coordinate is {v}; positions must be finite"),
                    ));
                }
                if v.abs() > MAX_MAGNITUDE {
                    return Err(CoreError::input(
                        format!("points[{i}, {k}]"),
                        format!("coordinate is {v}; |x| above {MAX_MAGNITUDE:e} cannot be squared safely (rescale)"),
                    ));
                }
                p[k] = v;
            }
            pts.push(p);
        }
        let given = h.len();
        let h = broadcast_positive("h", h, n)?;
        if let Some((i, &x)) = h
            .iter()
            .enumerate()
            .find(|(_, x)| !(MIN_MAGNITUDE..=MAX_MAGNITUDE).contains(*x))
        {
            let name = if given == 1 {
                "h".to_string()
            } else {
                format!("h[{i}]")
            };
            return Err(CoreError::input(
                name,
                format!(
                    "value is {x:e}; smoothing lengths must lie in [{MIN_MAGNITUDE:e}, {MAX_MAGNITUDE:e}] \
                     (h^3 must not overflow or underflow; rescale)"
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
        self.h.iter().map(|h| SUPPORT * h).collect()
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
                if crate::operators::wide_registers() {
                    // SAFETY: the CPU has AVX2 (checked just above)
                    return unsafe { self.volumes_avx2(kernel, nbrs, c * VOLUME_CHUNK, chunk) };
                }
                self.volumes_into(kernel, nbrs, c * VOLUME_CHUNK, chunk)
            });
        out
    }

    /// [`Cloud::volumes_into`] compiled for AVX2 (the same bits).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn volumes_avx2(
        &self,
        kernel: &Kernel,
        nbrs: &NeighbourList,
        first: usize,
        out: &mut [f64],
    ) {
        self.volumes_into(kernel, nbrs, first, out)
    }

    /// Volumes of particles `first..first + out.len()`; the kernel is
    /// evaluated per neighbourhood in one batch.
    #[inline(always)]
    fn volumes_into(&self, kernel: &Kernel, nbrs: &NeighbourList, first: usize, out: &mut [f64]) {
        let mut q2 = Vec::new();
        let mut w = Vec::new();
        for (k, v) in out.iter_mut().enumerate() {
            let i = first + k;
            let hi = self.h[i];
            let xi = &self.points[i];
            q2.clear();
            q2.extend(nbrs.of(i).iter().map(|&j| {
                let xj = &self.points[j as usize];
                let mut s = 0.0;
                for a in 0..D {
                    let d = (xj[a] - xi[a]) / hi;
                    s += d * d;
                }
                s
            }));
            w.resize(q2.len(), (0.0, 0.0, 0.0));
            kernel.radial_q2_batch(&q2, &mut w);
            // sum > 0: i itself contributes f(0) > 0
            let sum: f64 = w.iter().map(|r| r.0).sum();
            *v = hi.powi(D as i32) / (kernel.sigma() * sum);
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
    let out = match v.len() {
        1 => vec![v[0]; n],
        m if m == n => v.to_vec(),
        m => {
            return Err(CoreError::input(
                field,
                format!("expected 1 or {n} values (one per particle), got {m}"),
            ))
        }
    };
    for (i, &x) in out.iter().enumerate() {
        let ok = x.is_finite() && if strict { x > 0.0 } else { x >= 0.0 };
        if !ok {
            let name = if v.len() == 1 {
                field.to_string()
            } else {
                format!("{field}[{i}]")
            };
            let rule = if strict { "positive" } else { "non-negative" };
            return Err(CoreError::input(
                name,
                format!("value is {x}; it must be {rule} and finite"),
            ));
        }
    }
    Ok(out)
}

/// Validate a finite per-particle field of length n.
pub fn check_field(field: &str, v: &[f64], n: usize) -> Result<()> {
    if v.len() != n {
        return Err(CoreError::input(
            field,
            format!("expected {n} values (one per particle), got {}", v.len()),
        ));
    }
    if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(CoreError::input(
            format!("{field}[{i}]"),
            format!("value is {x}; it must be finite"),
        ));
    }
    Ok(())
}
