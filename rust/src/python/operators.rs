//! `shsph._core.Operators`: wraps [`crate::operators::Stencils`].

use std::sync::Arc;

use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::errors::{core_err, detached};
use crate::cloud::{copy_in_parts, Coordinates};
use crate::error::CoreError;
use crate::kernel::KernelKind;
use crate::operators::{Geometry, IllConditionedPolicy, LaplacianForm, StencilOptions, Stencils};
use crate::spectrum;

/// A caller's array as an owned vector, copied with the GIL held (no Python
/// thread may change it meanwhile): a contiguous one in `parts` parts on as
/// many threads once it is large ([`copy_in_parts`]), any other element by
/// element.
pub(super) fn owned(a: &PyReadonlyArray1<'_, f64>, parts: usize) -> Vec<f64> {
    match a.as_slice() {
        Ok(flat) => copy_in_parts(flat, parts),
        Err(_) => a.as_array().to_vec(), // not contiguous
    }
}

/// A sparse matrix as NumPy arrays (indptr, indices, data), as SciPy's CSR takes them.
type Csr<'py> = (
    Bound<'py, PyArray1<u64>>,
    Bound<'py, PyArray1<u32>>,
    Bound<'py, PyArray1<f64>>,
);

/// Compiled MSPH operators on a fixed particle cloud.
#[pyclass(module = "shsph._core", name = "Operators", frozen)]
pub struct Operators {
    inner: Stencils,
    workers: Workers,
}

/// Pools kept by [`thread_pool`], with the process that made them.
#[derive(Default)]
struct Kept {
    pid: u32,
    pools: std::collections::HashMap<usize, Arc<rayon::ThreadPool>>,
}

/// At most this many pools are kept.
const KEPT_MAX: usize = 4;

/// The rayon pool for `threads=n`; `None`: the default count, as rayon
/// reads it (`RAYON_NUM_THREADS` when a positive integer, else the core
/// count). Never rayon's global pool: a call runs its whole job inside a
/// pool (`install`), where a caller outside one would hop into the global
/// pool at every parallel loop (for a small scene's steps: ~15% of a paper
/// run) and a forked child would hang on the global pool's missing threads.
/// Pools of up to the machine's core count (and the default one) are kept
/// (at most [`KEPT_MAX`]) and shared by every later call asking for the same
/// count: starting one costs its threads' creation and, worse, their first
/// builds in cold memory (fresh thread stacks and allocator arenas: at 1e5
/// particles a new two-thread pool per build cost ~20% of the build). Other
/// pools are made per call and dropped with their object. A forked child
/// (whose copies of the pools have no threads: using one would hang) starts
/// with none: the inherited ones are forgotten, never touched, and an object
/// built before the fork finds its pool anew ([`Workers::now`]).
pub(crate) fn thread_pool(threads: Option<usize>) -> Result<Arc<rayon::ThreadPool>, CoreError> {
    use std::sync::{Mutex, OnceLock};
    static KEPT: OnceLock<Mutex<Kept>> = OnceLock::new();
    let make = |n: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .thread_name(|i| format!("shsph-{i}"))
            .build()
            .map(Arc::new)
            .map_err(|e| CoreError::input("threads", format!("cannot start {n} threads: {e}")))
    };
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    let (n, keep) = match threads {
        None => {
            let env = std::env::var("RAYON_NUM_THREADS").ok();
            let n = env
                .and_then(|s| s.trim().parse::<usize>().ok())
                .filter(|&n| n > 0);
            (n.unwrap_or(cores), true)
        }
        Some(0) => return Err(zero_threads()),
        Some(n) => (n, n <= cores),
    };
    if !keep {
        return make(n);
    }
    // (taken with the GIL held, as os.fork is: no thread holds it at a fork)
    // a poisoned lock (a panic elsewhere while held) still holds valid pools
    let mut kept = KEPT
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let pid = std::process::id();
    if kept.pid != pid {
        std::mem::forget(std::mem::take(&mut kept.pools));
        kept.pid = pid;
    }
    if let Some(p) = kept.pools.get(&n) {
        return Ok(Arc::clone(p));
    }
    let p = make(n)?;
    if kept.pools.len() < KEPT_MAX {
        kept.pools.insert(n, Arc::clone(&p));
    }
    Ok(p)
}

/// The error for `threads=0`, whatever the problem's size.
fn zero_threads() -> CoreError {
    CoreError::input("threads", "value is 0; it must be at least 1")
}

/// Problems with fewer particles than this run on the calling thread: handing
/// a call to a pool wakes a sleeping worker (~0.03-0.1 ms on this 2-vCPU VM,
/// per call and per parallel loop run from outside the pool), more than a
/// small problem's parallel work saves (a 1024-particle explicit step ran
/// slower on two threads than on one). The results are the same bits.
pub(crate) const SMALL: usize = 4096;

/// Where a call's work runs.
#[derive(Clone)]
pub(crate) enum Workers {
    /// a pool of [`thread_pool`] for `threads`, made in process `pid`
    Pool {
        pool: Arc<rayon::ThreadPool>,
        threads: Option<usize>,
        pid: u32,
    },
    /// the calling thread, as the one worker of its own pool ([`CALLER`])
    Caller,
}

impl Workers {
    /// The workers for a problem of `n` particles asked to run on `threads`
    /// (`threads=0` is refused whatever `n`).
    pub(crate) fn new(threads: Option<usize>, n: usize) -> Result<Self, CoreError> {
        if n < SMALL {
            if threads == Some(0) {
                return Err(zero_threads());
            }
            return Ok(Self::Caller);
        }
        Ok(Self::Pool {
            pool: thread_pool(threads)?,
            threads,
            pid: std::process::id(),
        })
    }

    /// How many threads a call's work runs on.
    pub(crate) fn threads(&self) -> usize {
        match self {
            Self::Pool { pool, .. } => pool.current_num_threads(),
            Self::Caller => 1,
        }
    }

    /// Where this call runs, resolved with the GIL held (the kept pools'
    /// lock is only taken with it): an object's pool made before a fork has
    /// no threads in the child, which gets (and keeps) its own; a thread
    /// without a [`CALLER`] pool runs small calls on the one-thread kept pool.
    pub(crate) fn now(&self) -> Result<Now, CoreError> {
        match self {
            Self::Pool { pool, threads, pid } => {
                if *pid == std::process::id() {
                    Ok(Now::Pool(Arc::clone(pool)))
                } else {
                    thread_pool(*threads).map(Now::Pool)
                }
            }
            Self::Caller if CALLER.with(Option::is_some) => Ok(Now::Caller),
            Self::Caller => thread_pool(Some(1)).map(Now::Pool),
        }
    }
}

/// [`Workers`] resolved for one call.
pub(crate) enum Now {
    Pool(Arc<rayon::ThreadPool>),
    /// this thread's [`CALLER`] pool (present: checked by [`Workers::now`]
    /// on this thread)
    Caller,
}

impl Now {
    /// Run `f` here (the caller waits); on the thread that resolved it.
    pub(crate) fn install<T: Send>(&self, f: impl FnOnce() -> T + Send) -> T {
        match self {
            Self::Pool(p) => p.install(f),
            Self::Caller => {
                let mut f = Some(f);
                let done = CALLER.with(|p| p.as_ref().map(|p| p.install(f.take().expect("once"))));
                // (never None: Workers::now checked it on this thread)
                done.unwrap_or_else(|| f.take().expect("once")())
            }
        }
    }
}

/// At most this many threads get a [`CALLER`] pool: rayon leaks such a
/// pool's registry when its thread ends (~8 kB), so a program that makes
/// small calls from thousands of short-lived threads would leak without
/// bound; threads beyond the first 64 run small calls on the one-thread kept
/// pool instead (a hand-off per call, no leak).
const CALLER_MAX: usize = 64;

static CALLERS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

std::thread_local! {
    /// A one-thread pool whose worker is this thread (`use_current_thread`):
    /// installing into it runs the job right here, and every parallel loop
    /// inside it runs serially on this thread, never hopping to another
    /// thread (nor to rayon's global pool). Built on a thread's first small
    /// call, for the first [`CALLER_MAX`] threads; None beyond them or
    /// where this thread already belongs to a pool. A forked child's thread
    /// keeps its pool: its one worker is that thread itself.
    static CALLER: Option<rayon::ThreadPool> = {
        use std::sync::atomic::Ordering;
        (CALLERS.fetch_add(1, Ordering::Relaxed) < CALLER_MAX)
            .then(|| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(1)
                    .use_current_thread()
                    .build()
                    .ok()
            })
            .flatten()
    };
}

/// A spectrum estimate as the dict both `stability` methods return.
pub fn spectrum_dict<'py>(py: Python<'py>, s: &spectrum::Spectrum) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("max_real_eigenvalue", s.max_real)?;
    d.set_item("spectral_radius", s.spectral_radius)?;
    d.set_item("stable_dt_explicit", s.stable_dt)?;
    d.set_item("real_bound", s.real_bound)?;
    d.set_item("mode_particles", s.mode_particles.clone())?;
    Ok(d)
}

#[pymethods]
impl Operators {
    /// Build the stencils. `points` is flat row-major (N * dim).
    #[new]
    #[pyo3(signature = (points, dim, h, volumes=None, kernel="revised_gaussian", order=2,
                        geometry="planar", on_ill_conditioned="error", max_condition=1e8,
                        threads=None, derivatives=true, laplacian=None,
                        laplacian_form="default"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        points: PyReadonlyArray1<'_, f64>,
        dim: usize,
        h: PyReadonlyArray1<'_, f64>,
        volumes: Option<PyReadonlyArray1<'_, f64>>,
        kernel: &str,
        order: usize,
        geometry: &str,
        on_ill_conditioned: &str,
        max_condition: f64,
        threads: Option<usize>,
        derivatives: bool,
        laplacian: Option<bool>,
        laplacian_form: &str,
    ) -> PyResult<Self> {
        let parse = || -> Result<_, CoreError> {
            Ok(StencilOptions {
                kernel: KernelKind::from_name(kernel)?,
                order,
                geometry: Geometry::from_name(geometry)?,
                policy: IllConditionedPolicy::from_name(on_ill_conditioned)?,
                max_condition,
                derivatives,
                laplacian: laplacian.unwrap_or(true),
                laplacian_form: LaplacianForm::from_name(laplacian_form)?,
            })
        };
        let options = parse().map_err(|e| core_err(py, e))?;
        let n = points.len()? / dim.max(1);
        let workers = Workers::new(threads, n).map_err(|e| core_err(py, e))?;
        // copy once into owned buffers (the points become the cloud's own),
        // then work without the GIL
        let parts = workers.threads();
        let points = owned(&points, parts);
        let h = owned(&h, parts);
        let volumes = volumes.map(|v| owned(&v, parts));
        let inner = detached(py, &workers, move || {
            let points = Coordinates::Owned(points);
            Stencils::build_from(points, dim, &h, volumes.as_deref(), options, None)
        })?;
        Ok(Self { inner, workers })
    }

    /// Number of particles.
    fn __len__(&self) -> usize {
        self.inner.len()
    }

    /// Spatial dimension.
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim
    }

    /// Number of (particle, neighbour) pairs.
    #[getter]
    fn nnz(&self) -> usize {
        self.inner.neighbours.nnz()
    }

    /// Names of the derivative columns in order.
    #[getter]
    fn derivative_names(&self) -> Vec<String> {
        self.inner.derivative_names()
    }

    /// Bytes held by the compiled operators.
    #[getter]
    fn memory_bytes(&self) -> usize {
        self.inner.memory_bytes()
    }

    /// Volumes used in the moment sums (given or estimated).
    #[getter]
    fn volumes<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.volumes.clone().into_pyarray(py)
    }

    /// All derivatives of `values`, one array per name in `derivative_names`.
    fn derivatives<'py>(
        &self,
        py: Python<'py>,
        values: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Vec<Bound<'py, PyArray1<f64>>>> {
        let values = values.as_array().to_vec();
        let inner = &self.inner;
        let cols = detached(py, &self.workers, move || inner.derivatives(&values))?;
        Ok(cols.into_iter().map(|c| c.into_pyarray(py)).collect())
    }

    /// The Laplacian of `values` (axisymmetric when built so).
    fn laplacian<'py>(
        &self,
        py: Python<'py>,
        values: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let values = values.as_array().to_vec();
        let inner = &self.inner;
        let out = detached(py, &self.workers, move || inner.laplacian(&values))?;
        Ok(out.into_pyarray(py))
    }

    /// Apply the Laplacian `repeats` times to the same input (for benchmarks:
    /// no conversion per apply). Returns the last result.
    fn laplacian_repeat<'py>(
        &self,
        py: Python<'py>,
        values: PyReadonlyArray1<'py, f64>,
        repeats: usize,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let values = values.as_array().to_vec();
        let inner = &self.inner;
        let out = detached(py, &self.workers, move || {
            let mut out = vec![0.0; inner.len()];
            for _ in 0..repeats.max(1) {
                inner.laplacian_into(&values, &mut out)?;
            }
            Ok(out)
        })?;
        Ok(out.into_pyarray(py))
    }

    /// Per-particle diagnostics: neighbours, condition_number, order_used.
    fn diagnostics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = &self.inner.diagnostics;
        let out = PyDict::new(py);
        out.set_item("neighbours", d.neighbours.clone().into_pyarray(py))?;
        out.set_item(
            "condition_number",
            d.condition_number.clone().into_pyarray(py),
        )?;
        out.set_item("order_used", d.order_used.clone().into_pyarray(py))?;
        Ok(out)
    }

    /// Spectrum estimate of the Laplacian restricted to the particles not in
    /// `fixed`: max_real_eigenvalue, spectral_radius, stable_dt_explicit (for
    /// unit diffusivity), real_bound (Gershgorin), mode_particles.
    #[pyo3(signature = (fixed=None))]
    fn stability<'py>(
        &self,
        py: Python<'py>,
        fixed: Option<Vec<bool>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let n = self.inner.len();
        if self.inner.laplacian.is_empty() {
            return Err(core_err(
                py,
                CoreError::input("laplacian", "built without a Laplacian"),
            ));
        }
        let free: Vec<bool> = match fixed {
            None => vec![true; n],
            Some(f) if f.len() == n => f.iter().map(|x| !x).collect(),
            Some(f) => {
                return Err(core_err(
                    py,
                    CoreError::input("fixed", format!("expected {n} flags, got {}", f.len())),
                ))
            }
        };
        let inner = &self.inner;
        let s = detached(py, &self.workers, move || {
            Ok(spectrum::estimate(
                &inner.neighbours,
                &inner.laplacian,
                &free,
            ))
        })?;
        spectrum_dict(py, &s)
    }

    /// Per-particle relative residual of the default Laplacian's moment
    /// conditions (0: exact for quadratics; NaN for the MSPH form).
    fn laplacian_residual<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner
            .diagnostics
            .laplacian_residual
            .clone()
            .into_pyarray(py)
    }

    /// The Laplacian as CSR arrays (indptr, indices, data), for SciPy.
    fn laplacian_csr<'py>(&self, py: Python<'py>) -> PyResult<Csr<'py>> {
        if self.inner.laplacian.is_empty() {
            return Err(core_err(
                py,
                CoreError::input(
                    "laplacian",
                    "these operators were built without a Laplacian",
                ),
            ));
        }
        let nb = &self.inner.neighbours;
        let indptr: Vec<u64> = nb.offsets().iter().map(|&o| o as u64).collect();
        Ok((
            indptr.into_pyarray(py),
            nb.indices().to_vec().into_pyarray(py),
            self.inner.laplacian.clone().into_pyarray(py),
        ))
    }
}
