//! Compiled MSPH operators: per-particle moment systems turned into sparse
//! stencils (one weight per neighbour per derivative), so that applying an
//! operator to a field is a parallel sparse mat-vec.
//!
//! The Laplacian is compiled into its own weight array (streamed alone when
//! time stepping): planar `sum_a f_aa`, or axisymmetric (x = r, y = z)
//! `f_rr + f_r / r + f_zz`, replaced on the axis (r <= 1e-9 h_i) by its limit
//! `2 f_rr + f_zz` (since f_r -> 0 and f_r / r -> f_rr).

use nalgebra::{Const, DimMin};
use rayon::prelude::*;

use crate::cloud::{broadcast_positive, check_field, Cloud, Coordinates};
use crate::error::{CoreError, Result};
use crate::kernel::{Kernel, KernelKind};
use crate::moments::lanes::{self, LANES};
use crate::moments::{self, derivative_names, system_size, Failure, Neighbourhood};
use crate::neighbours::NeighbourList;
use crate::positive;
use crate::quartic;
use crate::sparse;

/// Particles per parallel work item when building.
const CHUNK: usize = 1024;

/// Relative distance from the axis (in units of h_i) below which a particle is on it.
pub const AXIS_TOLERANCE: f64 = 1e-9;

/// Planar or axisymmetric (x is r, y is z) geometry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Geometry {
    Planar,
    Axisymmetric,
}

impl Geometry {
    /// Parse the Python-facing name.
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "planar" => Ok(Self::Planar),
            "axisymmetric" => Ok(Self::Axisymmetric),
            other => Err(CoreError::input(
                "geometry",
                format!("unknown geometry {other:?}; expected \"planar\" or \"axisymmetric\""),
            )),
        }
    }
}

/// Which discrete Laplacian the stencils compile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LaplacianForm {
    /// The stable default: M-matrix stencils (see [`crate::positive`]).
    Positive,
    /// The paper's direct form: sum of MSPH second derivatives (exact for
    /// quadratics, may have growing modes).
    Msph,
    /// Fourth order: least-squares stencils exact for quartics
    /// ([`crate::quartic`]), the M-matrix row where such a fit is not accepted.
    Quartic,
}

impl LaplacianForm {
    /// Parse the Python-facing name ("default" is the positive form).
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "default" | "positive" => Ok(Self::Positive),
            "msph" => Ok(Self::Msph),
            "quartic" => Ok(Self::Quartic),
            other => Err(CoreError::input(
                "laplacian",
                format!(
                    "unknown Laplacian {other:?}; expected \"default\" (stable), \"quartic\" \
                     (fourth order) or \"msph\" (the paper's)"
                ),
            )),
        }
    }
}

/// What to do with a particle whose system is singular, short of neighbours,
/// or above the condition threshold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IllConditionedPolicy {
    /// Fail with [`CoreError::IllConditioned`] naming the first such particle.
    Error,
    /// Fall back to order 1 (Hessian set to zero), then to a Shepard value
    /// (gradient and Hessian zero); the order used is recorded per particle.
    Fallback,
}

impl IllConditionedPolicy {
    /// Parse the Python-facing name.
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "error" => Ok(Self::Error),
            "fallback" => Ok(Self::Fallback),
            other => Err(CoreError::input(
                "on_ill_conditioned",
                format!("unknown policy {other:?}; expected \"error\" or \"fallback\""),
            )),
        }
    }
}

/// Everything that defines a set of operators, beyond the particles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StencilOptions {
    pub kernel: KernelKind,
    /// 1 (value, gradient) or 2 (with the Hessian)
    pub order: usize,
    pub geometry: Geometry,
    pub policy: IllConditionedPolicy,
    /// Largest accepted dimensionless 1-norm condition number of B (default 1e8:
    /// weights then carry at most ~1e-8 relative round-off).
    pub max_condition: f64,
    /// Keep every derivative's weights (for [`Stencils::derivatives`]).
    pub derivatives: bool,
    /// Compile the Laplacian.
    pub laplacian: bool,
    /// Which Laplacian (the MSPH form needs order 2).
    pub laplacian_form: LaplacianForm,
}

impl StencilOptions {
    /// The defaults, usable in constants.
    pub const DEFAULT: Self = Self {
        kernel: KernelKind::RevisedGaussian,
        order: 2,
        geometry: Geometry::Planar,
        policy: IllConditionedPolicy::Error,
        max_condition: 1e8,
        derivatives: true,
        laplacian: true,
        laplacian_form: LaplacianForm::Positive,
    };
}

impl Default for StencilOptions {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Per-particle diagnostics of a build.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Diagnostics {
    /// neighbours of each particle, itself included
    pub neighbours: Vec<u32>,
    /// dimensionless 1-norm condition number of the requested order's B
    /// (infinite when singular or short of neighbours)
    pub condition_number: Vec<f64>,
    /// order actually used: the requested one, or 1 / 0 (Shepard) after fallback
    pub order_used: Vec<u8>,
    /// relative residual of the positive Laplacian's moment conditions
    /// (0: exact for quadratics; NaN when that form is not built)
    pub laplacian_residual: Vec<f64>,
}

/// Compiled operators on a fixed cloud.
#[derive(Debug, Clone)]
pub struct Stencils {
    pub dim: usize,
    pub options: StencilOptions,
    pub neighbours: NeighbourList,
    /// V_i used in the moment sums (given, or 1 / sum_j W_ij)
    pub volumes: Vec<f64>,
    /// `slots` weights per neighbour, neighbour-major (empty unless requested)
    pub weights: Vec<f64>,
    /// number of derivative slots (f, f_x, ...)
    pub slots: usize,
    /// Laplacian weights per neighbour (empty unless requested)
    pub laplacian: Vec<f64>,
    pub diagnostics: Diagnostics,
}

impl Stencils {
    /// Build from flat row-major `points` (N x dim), `h` (1 or N values) and
    /// optional volumes (N values; `None` estimates them).
    pub fn build(
        points: &[f64],
        dim: usize,
        h: &[f64],
        volumes: Option<&[f64]>,
        options: StencilOptions,
    ) -> Result<Self> {
        Self::build_rows(points, dim, h, volumes, options, None)
    }

    /// [`Self::build`], leaving out the rows flagged in `skip` (N flags; e.g.
    /// a heat solver's Dirichlet particles, whose rows no step reads): their
    /// neighbours and volumes are found as usual (other rows use them), but
    /// their systems are not solved, so they cannot fail, and their weights
    /// are zero; their condition number and residual are NaN and their order
    /// the requested one. Every other row has the bits of the full build.
    pub fn build_rows(
        points: &[f64],
        dim: usize,
        h: &[f64],
        volumes: Option<&[f64]>,
        options: StencilOptions,
        skip: Option<&[bool]>,
    ) -> Result<Self> {
        Self::build_from(
            Coordinates::Borrowed(points),
            dim,
            h,
            volumes,
            options,
            skip,
        )
    }

    /// [`Self::build_rows`] on borrowed or owned coordinates: owned ones
    /// become the cloud's points without a copy (a binding's own copy of a
    /// caller's array).
    pub fn build_from(
        points: Coordinates<'_>,
        dim: usize,
        h: &[f64],
        volumes: Option<&[f64]>,
        options: StencilOptions,
        skip: Option<&[bool]>,
    ) -> Result<Self> {
        derivative_names(dim, options.order)?;
        match (dim, options.order) {
            (1, 1) => Self::build_dim::<1, 2>(points, h, volumes, options, skip),
            (1, _) => Self::build_dim::<1, 3>(points, h, volumes, options, skip),
            (2, 1) => Self::build_dim::<2, 3>(points, h, volumes, options, skip),
            (2, _) => Self::build_dim::<2, 6>(points, h, volumes, options, skip),
            (3, 1) => Self::build_dim::<3, 4>(points, h, volumes, options, skip),
            (_, _) => Self::build_dim::<3, 10>(points, h, volumes, options, skip),
        }
    }

    fn build_dim<const D: usize, const M: usize>(
        points: Coordinates<'_>,
        h: &[f64],
        volumes: Option<&[f64]>,
        options: StencilOptions,
        skip: Option<&[bool]>,
    ) -> Result<Self>
    where
        Const<M>: DimMin<Const<M>, Output = Const<M>>,
    {
        if options.laplacian && options.laplacian_form == LaplacianForm::Msph && options.order < 2 {
            return Err(CoreError::input(
                "order",
                "the MSPH Laplacian needs second derivatives: use order=2 (or the default Laplacian)",
            ));
        }
        if !(options.max_condition > 1.0) {
            return Err(CoreError::input(
                "max_condition",
                format!("value is {}; it must exceed 1", options.max_condition),
            ));
        }
        let cloud = Cloud::<D>::from_coordinates(points, h)?;
        if let Some(s) = skip.filter(|s| s.len() != cloud.len()) {
            return Err(CoreError::input(
                "skip",
                format!("expected {} flags, got {}", cloud.len(), s.len()),
            ));
        }
        if options.geometry == Geometry::Axisymmetric {
            if D != 2 {
                return Err(CoreError::input(
                    "geometry",
                    format!("axisymmetric geometry needs 2D points (r, z), got dimension {D}"),
                ));
            }
            if let Some(i) = cloud.points.iter().position(|p| p[0] < 0.0) {
                return Err(CoreError::input(
                    format!("points[{i}, 0]"),
                    format!(
                        "r = {} is negative; axisymmetric geometry needs r >= 0",
                        cloud.points[i][0]
                    ),
                ));
            }
        }
        let kernel = Kernel::new(options.kernel, D)?;
        let nbrs = cloud.neighbours()?;
        let volumes = match volumes {
            Some(v) => broadcast_positive("volumes", v, cloud.len())
                .and_then(|v| check_field("volumes", &v, cloud.len()).map(|_| v))?,
            None => cloud.estimate_volumes(&kernel, &nbrs),
        };
        Self::assemble::<D, M>(&cloud, &kernel, nbrs, volumes, options, skip)
    }

    /// Solve every particle's system (order M) and compile the stencils.
    fn assemble<const D: usize, const M: usize>(
        cloud: &Cloud<D>,
        kernel: &Kernel,
        nbrs: NeighbourList,
        volumes: Vec<f64>,
        options: StencilOptions,
        skip: Option<&[bool]>,
    ) -> Result<Self>
    where
        Const<M>: DimMin<Const<M>, Output = Const<M>>,
    {
        let n = cloud.len();
        let nnz = nbrs.nnz();
        let mut weights = vec![0.0; if options.derivatives { nnz * M } else { 0 }];
        let mut laplacian = vec![0.0; if options.laplacian { nnz } else { 0 }];
        let mut cond = vec![0.0; n];
        let mut order_used = vec![0u8; n];
        // zeroed (calloc: no serial pass over N); each chunk sets its NaNs
        let mut residual = vec![0.0; n];
        let bounds: Vec<usize> = (0..=n.div_ceil(CHUNK))
            .map(|c| nbrs.offsets()[(c * CHUNK).min(n)])
            .collect();
        let w_chunks = sparse::split_by(
            &mut weights,
            &bounds,
            if options.derivatives { M } else { 0 },
        );
        let l_chunks = sparse::split_by(&mut laplacian, &bounds, usize::from(options.laplacian));
        let results: Vec<Result<()>> = w_chunks
            .into_par_iter()
            .zip(l_chunks)
            .zip(
                cond.par_chunks_mut(CHUNK)
                    .zip(order_used.par_chunks_mut(CHUNK)),
            )
            .zip(residual.par_chunks_mut(CHUNK))
            .enumerate()
            .map(|(c, (((w_out, l_out), (cond_out, order_out)), res_out))| {
                crate::pages::populate(w_out);
                crate::pages::populate(l_out);
                res_out.fill(f64::NAN); // a residual only where a positive form sets one
                let chunk = Chunk {
                    first: c * CHUNK,
                    n,
                    cloud,
                    kernel,
                    nbrs: &nbrs,
                    volumes: &volumes,
                    options: &options,
                    skip,
                };
                #[cfg(target_arch = "x86_64")]
                if widest_registers() {
                    // SAFETY: the CPU has AVX-512F (checked just above)
                    return unsafe {
                        chunk.solve_avx512::<M>(w_out, l_out, cond_out, order_out, res_out)
                    };
                }
                #[cfg(target_arch = "x86_64")]
                if wide_registers() {
                    // SAFETY: the CPU has AVX2 (checked just above)
                    return unsafe {
                        chunk.solve_avx2::<M>(w_out, l_out, cond_out, order_out, res_out)
                    };
                }
                chunk.solve::<crate::lane::Portable<LANES>, LANES, M>(
                    w_out, l_out, cond_out, order_out, res_out,
                )
            })
            .collect();
        // the first failure in particle order, whatever the thread count
        results.into_iter().collect::<Result<Vec<()>>>()?;
        let counts = crate::cloud::collect_indexed(n, |i| nbrs.count(i) as u32);
        Ok(Self {
            dim: D,
            options,
            neighbours: nbrs,
            volumes,
            weights: if options.derivatives {
                weights
            } else {
                Vec::new()
            },
            slots: M,
            laplacian,
            diagnostics: Diagnostics {
                neighbours: counts,
                condition_number: cond,
                order_used,
                laplacian_residual: residual,
            },
        })
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.neighbours.len()
    }

    /// True for an empty operator (never after a successful build).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Names of the derivative columns, slot order.
    pub fn derivative_names(&self) -> Vec<String> {
        derivative_names(self.dim, self.options.order).unwrap_or_default()
    }

    /// All derivatives of `values`, interleaved (`out[i * slots + m]`), without
    /// allocating: for time loops. Lengths are the caller's responsibility.
    pub fn derivatives_into(&self, values: &[f64], out: &mut [f64]) {
        sparse::apply_blocked(&self.neighbours, &self.weights, self.slots, values, out);
    }

    /// All derivatives of `values` at every particle: `slots` vectors of length N.
    pub fn derivatives(&self, values: &[f64]) -> Result<Vec<Vec<f64>>> {
        check_field("values", values, self.len())?;
        if self.weights.is_empty() {
            return Err(CoreError::input(
                "derivatives",
                "these operators were built without derivative stencils",
            ));
        }
        let m = self.slots;
        let mut interleaved = vec![0.0; self.len() * m];
        sparse::apply_blocked(&self.neighbours, &self.weights, m, values, &mut interleaved);
        overflowed(values, &interleaved, m)?;
        Ok((0..m)
            .map(|k| interleaved.iter().skip(k).step_by(m).copied().collect())
            .collect())
    }

    /// The (planar or axisymmetric) Laplacian of `values`, into `out`.
    pub fn laplacian_into(&self, values: &[f64], out: &mut [f64]) -> Result<()> {
        check_field("values", values, self.len())?;
        if self.laplacian.is_empty() {
            return Err(CoreError::input(
                "laplacian",
                "these operators were built without a Laplacian stencil (order=2 needed)",
            ));
        }
        if out.len() != self.len() {
            return Err(CoreError::input(
                "out",
                format!("expected {} values, got {}", self.len(), out.len()),
            ));
        }
        sparse::apply(&self.neighbours, &self.laplacian, values, out);
        overflowed(values, out, 1)
    }

    /// The Laplacian of `values`.
    pub fn laplacian(&self, values: &[f64]) -> Result<Vec<f64>> {
        let mut out = vec![0.0; self.len()];
        self.laplacian_into(values, &mut out)?;
        Ok(out)
    }

    /// Bytes held by the compiled operators (neighbours, weights, volumes, diagnostics).
    pub fn memory_bytes(&self) -> usize {
        self.neighbours.memory_bytes()
            + 8 * (self.weights.len() + self.laplacian.len() + self.volumes.len())
            + self.len() * (4 + 8 + 1)
    }
}

/// Finite values can still give an infinite derivative (magnitudes near
/// f64::MAX times weights ~ 1/h^2): report it rather than return inf.
fn overflowed(values: &[f64], out: &[f64], slots: usize) -> Result<()> {
    match out.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(k) => {
            let big = values.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            Err(CoreError::input(
                "values",
                format!(
                    "the result overflows at particle {}: values of magnitude up to {big:e} are \
                     too large for these stencils (rescale them)",
                    k / slots
                ),
            ))
        }
    }
}

/// True when the build may use its AVX2 code path: the CPU has AVX2 and the
/// environment variable `SHSPH_PORTABLE` is unset (set it to force the
/// portable path, e.g. to check that both give the same bits).
#[cfg(target_arch = "x86_64")]
pub(crate) fn wide_registers() -> bool {
    static WIDE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *WIDE.get_or_init(|| {
        std::is_x86_feature_detected!("avx2") && std::env::var_os("SHSPH_PORTABLE").is_none()
    })
}

/// True when the build's lane code may use AVX-512F (eight particles per
/// register): the CPU has it, [`wide_registers`] holds, and the environment
/// variable `SHSPH_NO_AVX512` is unset (set it to run the AVX2 lanes, e.g. to
/// compare them; every path gives the same bits).
#[cfg(target_arch = "x86_64")]
pub(crate) fn widest_registers() -> bool {
    static WIDEST: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *WIDEST.get_or_init(|| {
        wide_registers()
            && std::is_x86_feature_detected!("avx512f")
            && std::env::var_os("SHSPH_NO_AVX512").is_none()
    })
}

/// One parallel work item of the build: particles `first..first + CHUNK`.
struct Chunk<'a, const D: usize> {
    first: usize,
    n: usize,
    cloud: &'a Cloud<D>,
    kernel: &'a Kernel,
    nbrs: &'a NeighbourList,
    volumes: &'a [f64],
    options: &'a StencilOptions,
    /// rows left out (see [`Stencils::build_rows`])
    skip: Option<&'a [bool]>,
}

impl<const D: usize> Chunk<'_, D> {
    /// The chunk compiled for AVX2, the moment systems of four particles in
    /// one register's lanes: the same arithmetic per lane (Rust never fuses
    /// or reorders floating-point operations), so the bits are those of the
    /// portable build.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn solve_avx2<const M: usize>(
        &self,
        w_out: &mut [f64],
        l_out: &mut [f64],
        cond_out: &mut [f64],
        order_out: &mut [u8],
        res_out: &mut [f64],
    ) -> Result<()>
    where
        Const<M>: DimMin<Const<M>, Output = Const<M>>,
    {
        self.solve::<crate::lane::Avx, 4, M>(w_out, l_out, cond_out, order_out, res_out)
    }

    /// The chunk compiled for AVX-512F, eight particles per register (the
    /// same bits, as for AVX2).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn solve_avx512<const M: usize>(
        &self,
        w_out: &mut [f64],
        l_out: &mut [f64],
        cond_out: &mut [f64],
        order_out: &mut [u8],
        res_out: &mut [f64],
    ) -> Result<()>
    where
        Const<M>: DimMin<Const<M>, Output = Const<M>>,
    {
        self.solve::<crate::lane::Avx512, 8, M>(w_out, l_out, cond_out, order_out, res_out)
    }

    /// Solve every particle of the chunk, `W` at a time in the lanes of
    /// `L`, and write its stencils and diagnostics.
    #[inline(always)]
    fn solve<L: crate::lane::Lane<W>, const W: usize, const M: usize>(
        &self,
        w_out: &mut [f64],
        l_out: &mut [f64],
        cond_out: &mut [f64],
        order_out: &mut [u8],
        res_out: &mut [f64],
    ) -> Result<()>
    where
        Const<M>: DimMin<Const<M>, Output = Const<M>>,
    {
        let (cloud, kernel, nbrs, volumes, options) = (
            self.cloud,
            self.kernel,
            self.nbrs,
            self.volumes,
            self.options,
        );
        let (first, end) = (self.first, (self.first + CHUNK).min(self.n));
        // the quartic form falls back to the positive rows: neither needs the MSPH solve
        let positive = options.laplacian_form != LaplacianForm::Msph;
        let quartic = options.laplacian_form == LaplacianForm::Quartic;
        let msph_laplacian = options.laplacian && !positive;
        let solves = options.derivatives || msph_laplacian;
        let mut scratch = lanes::LaneScratch::<M, W>::default();
        let mut wbuf: Vec<f64> = Vec::new();
        let neighbourhood = |i: usize| Neighbourhood::of(cloud, nbrs, volumes, i);
        let skipped = |i: usize| self.skip.is_some_and(|s| s[i]);
        let base = nbrs.offsets()[first];
        // groups of W particles, their moment systems solved together
        // (each lane has the bits of the one-particle solve)
        for group in (first..end).step_by(W) {
            let size = (end - group).min(W);
            let nbs: [Neighbourhood<'_, D>; W] =
                std::array::from_fn(|l| neighbourhood(group + l.min(size - 1)));
            // (no closure here: it would not be compiled for the caller's AVX2)
            let solved = if solves && (group..group + size).any(|i| !skipped(i)) {
                Some(lanes::solve::<L, W, D, M>(
                    kernel,
                    &nbs[..size],
                    options.max_condition,
                    &mut scratch,
                ))
            } else {
                None
            };
            // per lane, where its stencil row starts (within the chunk) and
            // its neighbour count, when its solve is used (count 0: not), and
            // the inverse rows the stencils combine (the Laplacian's; every
            // derivative's)
            let mut rows = [0usize; W];
            let mut counts = [0usize; W];
            let mut lap_rows = [[0.0; W]; M];
            let mut inv_rows = [[[0.0; W]; M]; M];
            for (l, nb) in nbs.iter().enumerate().take(size) {
                let i = group + l;
                let k = i - first;
                if skipped(i) {
                    // weights stay zero (the outputs start zeroed)
                    cond_out[k] = f64::NAN;
                    order_out[k] = options.order as u8;
                    continue;
                }
                let count = nb.neighbours.len();
                let row = nbrs.offsets()[i] - base;
                let l_i: &mut [f64] = if options.laplacian {
                    &mut l_out[row..row + count]
                } else {
                    &mut []
                };
                match solved.as_ref().map(|s| &s[l]) {
                    Some(Ok((c_i, inv))) => {
                        // written below, in lanes
                        (rows[l], counts[l]) = (row, count);
                        cond_out[k] = *c_i;
                        order_out[k] = options.order as u8;
                        if msph_laplacian {
                            let c = laplacian_row::<D, M>(options.geometry, nb, inv);
                            for (dst, x) in lap_rows.iter_mut().zip(c) {
                                dst[l] = x;
                            }
                        }
                        if options.derivatives {
                            for (dst, src) in inv_rows.iter_mut().zip(inv) {
                                for (d, x) in dst.iter_mut().zip(src) {
                                    d[l] = *x;
                                }
                            }
                        }
                    }
                    Some(Err(failure)) => {
                        let w_i = if options.derivatives {
                            &mut w_out[row * M..(row + count) * M]
                        } else {
                            // scratch for the fallbacks only, which zero it first
                            if wbuf.len() < count * M {
                                wbuf.resize(count * M, 0.0);
                            }
                            &mut wbuf[..count * M]
                        };
                        let msph_lap: &mut [f64] = if positive { &mut [] } else { &mut *l_i };
                        let (c_i, o_i) =
                            fall_back::<D, M>(kernel, nb, options, i, w_i, msph_lap, *failure)?;
                        cond_out[k] = c_i;
                        order_out[k] = o_i;
                    }
                    None => {
                        cond_out[k] = f64::NAN;
                        order_out[k] = options.order as u8;
                    }
                }
                if options.laplacian && positive {
                    res_out[k] = if quartic
                        && quartic::laplacian_weights::<D>(kernel, i, nb, options.geometry, l_i)
                    {
                        0.0 // exact for quartics
                    } else {
                        positive::laplacian_weights::<D>(kernel, i, nb, options.geometry, l_i)
                    };
                }
            }
            if counts == [0; W] {
                continue;
            }
            // the solved lanes' stencils, one neighbour slot of every lane at a time
            let used = |t: usize, l: usize| t < counts[l];
            if msph_laplacian {
                lanes::combine::<L, W, M>(&lap_rows, &scratch, |t, v| {
                    for l in 0..size {
                        if used(t, l) {
                            l_out[rows[l] + t] = v[l];
                        }
                    }
                });
            }
            if options.derivatives {
                for (m, c) in inv_rows.iter().enumerate() {
                    lanes::combine::<L, W, M>(c, &scratch, |t, v| {
                        for l in 0..size {
                            if used(t, l) {
                                w_out[(rows[l] + t) * M + m] = v[l];
                            }
                        }
                    });
                }
            }
        }
        Ok(())
    }
}

/// Particle i after its order-M solve failed (`failure`, with the condition
/// number): an error under the `error` policy, else its weights at a lower
/// order (`M` per neighbour into `w`, scratch unless `options.derivatives`)
/// and a zero Laplacian (`lap`, when given). Returns (condition number of
/// the requested order, order used).
#[inline(always)]
fn fall_back<const D: usize, const M: usize>(
    kernel: &Kernel,
    nb: &Neighbourhood<'_, D>,
    options: &StencilOptions,
    i: usize,
    w: &mut [f64],
    lap: &mut [f64],
    (failure, cond): (Failure, f64),
) -> Result<(f64, u8)> {
    let order = options.order as u8;
    if options.policy == IllConditionedPolicy::Error {
        return Err(ill_conditioned(
            i,
            nb.neighbours.len(),
            cond,
            options,
            D,
            failure,
        ));
    }
    // fallback: the Hessian (and so the Laplacian) is zero at lower orders
    lap.fill(0.0);
    w.fill(0.0);
    if order == 2 {
        // order 1 in the same neighbourhood: its slots are the prefix of order 2's
        let ok = match D {
            1 => solve_lower::<D, 2>(kernel, nb, options.max_condition, w, M),
            2 => solve_lower::<D, 3>(kernel, nb, options.max_condition, w, M),
            _ => solve_lower::<D, 4>(kernel, nb, options.max_condition, w, M),
        };
        if ok {
            return Ok((cond, 1));
        }
        w.fill(0.0);
    }
    moments::shepard::<D>(kernel, nb, w, M);
    Ok((cond, 0))
}

fn solve_lower<const D: usize, const L: usize>(
    kernel: &Kernel,
    nb: &Neighbourhood<'_, D>,
    max_condition: f64,
    wbuf: &mut [f64],
    stride: usize,
) -> bool
where
    Const<L>: DimMin<Const<L>, Output = Const<L>>,
{
    let mut scratch = moments::Scratch::<L>::default();
    match moments::solve::<D, L>(kernel, nb, max_condition, &mut scratch) {
        Ok((_, inv)) => {
            moments::weights_into(&inv, &scratch.psi, wbuf, stride);
            true
        }
        Err(_) => false,
    }
}

fn ill_conditioned(
    particle: usize,
    neighbours: usize,
    condition_number: f64,
    options: &StencilOptions,
    dim: usize,
    failure: Failure,
) -> CoreError {
    let need = system_size(dim, options.order);
    let hint = match failure {
        Failure::TooFewNeighbours => format!(
            "an order-{} system in {dim}D needs at least {need} neighbours: increase h",
            options.order
        ),
        Failure::Singular => "the neighbours are degenerate (coincident or collinear): \
                              increase h or use on_ill_conditioned=\"fallback\""
            .to_string(),
        Failure::IllConditioned => "increase h, lower the order, raise max_condition, \
                                    or use on_ill_conditioned=\"fallback\""
            .to_string(),
    };
    CoreError::IllConditioned {
        particle,
        neighbours,
        condition_number,
        threshold: options.max_condition,
        order: options.order,
        hint,
    }
}

/// The Laplacian as a combination of rows of the scaled inverse:
/// planar `sum_a [aa]`; axisymmetric `[rr] + [zz] + [r] / r`, or on the axis
/// `2 [rr] + [zz]`.
fn laplacian_row<const D: usize, const M: usize>(
    geometry: Geometry,
    nb: &Neighbourhood<'_, D>,
    inv: &[[f64; M]; M],
) -> [f64; M] {
    let mut c = [0.0; M];
    for a in 0..D {
        for (ck, x) in c.iter_mut().zip(&inv[1 + D + a]) {
            *ck += x;
        }
    }
    if geometry == Geometry::Axisymmetric {
        let r = nb.xi[0];
        let (row, factor) = if r <= AXIS_TOLERANCE * nb.h {
            (1 + D, 1.0) // 2 f_rr + f_zz
        } else {
            (1, 1.0 / r) // + f_r / r
        };
        for (ck, x) in c.iter_mut().zip(&inv[row]) {
            *ck += factor * x;
        }
    }
    c
}
