//! `shsph._core.HeatSolver`: wraps [`crate::heat::HeatSolver`].

use std::sync::Mutex;

use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;

use super::errors::{core_err, detached, lock};
use super::operators::{owned, Workers};
use crate::cloud::copy_in_parts;
use crate::conduction::ConductionForm;
use crate::error::CoreError;
use crate::heat::{HeatSetup, HeatSolver as Core, Integrator, Losses, Reaction};
use crate::kernel::KernelKind;
use crate::operators::{Geometry, StencilOptions};
use crate::spectrum::Spectrum;
use pyo3::types::PyDict;

/// Boolean flags per particle: a NumPy bool array (copied as it is) or any
/// sequence of bools (converted one by one).
#[derive(FromPyObject)]
pub enum Flags<'py> {
    Array(PyReadonlyArray1<'py, bool>),
    List(Vec<bool>),
}

impl Flags<'_> {
    fn into_vec(self) -> Vec<bool> {
        match self {
            Self::Array(a) => a.as_array().to_vec(),
            Self::List(v) => v,
        }
    }
}

/// The heat balance (6) on a particle cloud, marched by forward Euler.
#[pyclass(module = "shsph._core", name = "HeatSolver", frozen)]
pub struct HeatSolver {
    inner: Mutex<Core>,
    points: Vec<f64>,
    dim: usize,
    h_mean: f64,
    /// where the default-thread work (the build, the checks) runs
    workers: Workers,
    /// the spectrum, once checked (the operator is fixed)
    checked: Mutex<Option<Spectrum>>,
    /// Gershgorin has shown that the operator has no growing mode (enough
    /// for the implicit integrators; the spectrum itself is not estimated)
    growth_excluded: Mutex<bool>,
}

fn poisoned(py: Python<'_>) -> PyErr {
    core_err(
        py,
        CoreError::input("heat", "a previous call failed mid-step"),
    )
}

impl HeatSolver {
    /// Number of particles.
    pub(crate) fn len(&self) -> usize {
        self.points.len() / self.dim.max(1)
    }

    /// Validate `dt` and the integrator against the checked operator; the
    /// integrator and the substeps per step.
    fn plan_step(
        &self,
        py: Python<'_>,
        dt: f64,
        integrator: &str,
        subcycle: bool,
    ) -> PyResult<(Integrator, u64)> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(core_err(
                py,
                CoreError::input("dt", format!("value is {dt}; must be > 0")),
            ));
        }
        let integ = Integrator::from_name(integrator).map_err(|e| core_err(py, e))?;
        if !integ.is_explicit() {
            // A-stable: only a growing mode is refused, and Gershgorin often
            // excludes one without the Arnoldi estimate
            self.check_growth(py)?;
            return Ok((integ, 1));
        }
        let spec = self.check(py)?;
        let mut sub = 1u64;
        let limit = spec.stable_dt * integ.explicit_factor();
        if dt > limit {
            if !subcycle {
                return Err(core_err(
                    py,
                    CoreError::input(
                        "dt",
                        format!(
                            "{dt:e} s exceeds the explicit stability limit {limit:.6e} s of \
                             this operator; use dt <= {limit:.6e}, subcycle=True, or an implicit \
                             integrator (\"backward_euler\", \"crank_nicolson\")"
                        ),
                    ),
                ));
            }
            sub = (dt / (0.95 * limit)).ceil() as u64;
        }
        Ok((integ, sub))
    }

    /// The stability check (cached): raises UnstableOperatorError for an
    /// operator with a growing mode; returns its spectrum estimate.
    fn check(&self, py: Python<'_>) -> PyResult<Spectrum> {
        let mut cache = lock(py, &self.checked, || poisoned(py))?;
        if let Some(s) = cache.as_ref() {
            return Ok(s.clone());
        }
        let guard = lock(py, &self.inner, || poisoned(py))?;
        let solver: &Core = &guard;
        let (h, d) = (self.h_mean, self.dim);
        let s = detached(py, &self.workers, move || solver.check_stability(h, d))?;
        *cache = Some(s.clone());
        Ok(s)
    }

    /// Refuse an operator with a growing mode (UnstableOperatorError), by the
    /// Gershgorin bound where it suffices (cached), else the full check.
    fn check_growth(&self, py: Python<'_>) -> PyResult<()> {
        if lock(py, &self.checked, || poisoned(py))?.is_some()
            || *lock(py, &self.growth_excluded, || poisoned(py))?
        {
            return Ok(());
        }
        // the flag's lock is not held while the GIL is released
        let proven = {
            let guard = lock(py, &self.inner, || poisoned(py))?;
            let solver: &Core = &guard;
            detached(py, &self.workers, move || Ok(solver.growth_excluded()))?
        };
        if proven {
            *lock(py, &self.growth_excluded, || poisoned(py))? = true;
            return Ok(());
        }
        self.check(py).map(|_| ())
    }

    /// A copy of the solver and its 2D points (in the order given), for a
    /// coupled Simulation.
    pub fn snapshot(&self, py: Python<'_>) -> PyResult<(Core, Vec<[f64; 2]>)> {
        if self.dim != 2 {
            return Err(core_err(
                py,
                CoreError::input("heat", "a scene's thermal cloud must be 2D (r, z)"),
            ));
        }
        let solver = lock(py, &self.inner, || poisoned(py))?.clone();
        let pts = self.points.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
        Ok((solver, pts))
    }
}

#[pymethods]
impl HeatSolver {
    #[new]
    #[pyo3(signature = (points, dim, h, rho, heat_capacity, conductivity, initial, conversion,
                        geometry="planar", kernel="revised_gaussian", laplacian="default", reaction=None, fixed=None,
                        area_per_volume=None, h_conv=None, emissivity=None, ambient=300.0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        points: PyReadonlyArray1<'_, f64>,
        dim: usize,
        h: PyReadonlyArray1<'_, f64>,
        rho: PyReadonlyArray1<'_, f64>,
        heat_capacity: PyReadonlyArray1<'_, f64>,
        conductivity: PyReadonlyArray1<'_, f64>,
        initial: PyReadonlyArray1<'_, f64>,
        conversion: PyReadonlyArray1<'_, f64>,
        geometry: &str,
        kernel: &str,
        laplacian: &str,
        reaction: Option<(f64, f64, f64, f64)>,
        fixed: Option<Flags<'_>>,
        area_per_volume: Option<PyReadonlyArray1<'_, f64>>,
        h_conv: Option<PyReadonlyArray1<'_, f64>>,
        emissivity: Option<PyReadonlyArray1<'_, f64>>,
        ambient: f64,
    ) -> PyResult<Self> {
        let parse = || -> Result<(StencilOptions, ConductionForm), CoreError> {
            Ok((
                StencilOptions {
                    kernel: KernelKind::from_name(kernel)?,
                    geometry: Geometry::from_name(geometry)?,
                    ..Default::default()
                },
                ConductionForm::from_name(laplacian)?,
            ))
        };
        let (options, form) = parse().map_err(|e| core_err(py, e))?;
        // every array copied once with the GIL held, a large one in parts
        // (a 1e7-point cloud's serial copies were ~0.25 s of a 4.5 s build)
        let workers =
            Workers::new(None, points.len()? / dim.max(1)).map_err(|e| core_err(py, e))?;
        let parts = workers.threads();
        let copy = |a: PyReadonlyArray1<'_, f64>| owned(&a, parts);
        let pts = copy(points);
        let h = copy(h);
        let h_mean = h.iter().sum::<f64>() / h.len().max(1) as f64;
        let setup = HeatSetup {
            points: copy_in_parts(&pts, parts),
            dim,
            h,
            options,
            form,
            rho: copy(rho),
            cp: copy(heat_capacity),
            conductivity: copy(conductivity),
            initial: copy(initial),
            conversion: copy(conversion),
            reaction: reaction.map(|(heat, k0, activation, order)| Reaction {
                heat,
                k0,
                activation,
                order,
            }),
            fixed: fixed.map(Flags::into_vec).unwrap_or_default(),
            area_per_volume: area_per_volume.map(copy).unwrap_or_default(),
            losses: Losses {
                h_conv: h_conv.map_or(vec![0.0], copy),
                emissivity: emissivity.map_or(vec![0.0], copy),
                ambient,
            },
        };
        let inner = detached(py, &workers, move || Core::new(setup))?;
        Ok(Self {
            inner: Mutex::new(inner),
            points: pts,
            dim,
            h_mean,
            workers,
            checked: Mutex::new(None),
            growth_excluded: Mutex::new(false),
        })
    }

    /// Take `steps` steps of `dt` seconds without the GIL. The operator's
    /// stability is checked first (UnstableOperatorError). An explicit `dt`
    /// above the stable limit is refused with the limit in the message, unless
    /// `subcycle`, which splits each step into stable substeps (returned).
    /// `threads`: the number of threads for the steps (None:
    /// `RAYON_NUM_THREADS` or all cores; under [`super::operators::SMALL`]
    /// particles the calling thread alone); the build and the stability
    /// checks run on the default threads. Results are bit-for-bit the same
    /// for any number.
    #[pyo3(signature = (steps, dt, integrator="forward_euler", subcycle=false, threads=None))]
    fn advance(
        &self,
        py: Python<'_>,
        steps: u64,
        dt: f64,
        integrator: &str,
        subcycle: bool,
        threads: Option<usize>,
    ) -> PyResult<u64> {
        let workers = Workers::new(threads, self.len()).map_err(|e| core_err(py, e))?;
        let (integ, sub) = self.plan_step(py, dt, integrator, subcycle)?;
        let mut guard = lock(py, &self.inner, || poisoned(py))?;
        let solver: &mut Core = &mut guard;
        detached(py, &workers, move || {
            // every step has the same length: one fused run of steps * sub
            let total = steps.checked_mul(sub).ok_or_else(|| {
                CoreError::input("steps", format!("{steps} steps of {sub} substeps overflow"))
            })?;
            solver.advance(integ, dt / sub as f64, total)?;
            Ok(sub)
        })
    }

    /// The number of substeps that `advance` would split each step of `dt`
    /// seconds into (1 unless `subcycle` and `dt` exceeds the explicit limit),
    /// with the same checks and errors, without stepping.
    #[pyo3(signature = (dt, integrator="forward_euler", subcycle=false))]
    fn substeps(&self, py: Python<'_>, dt: f64, integrator: &str, subcycle: bool) -> PyResult<u64> {
        Ok(self.plan_step(py, dt, integrator, subcycle)?.1)
    }

    /// The stability check's figures: max_real_eigenvalue, spectral_radius,
    /// stable_dt_explicit (s), real_bound, mode_particles.
    fn stability<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.check(py)?;
        super::operators::spectrum_dict(py, &s)
    }

    /// Temperatures (K).
    fn temperature<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let s = lock(py, &self.inner, || poisoned(py))?;
        Ok(s.in_input_order(s.temperature()).into_pyarray(py))
    }

    /// Conversions in [0, 1].
    fn conversion<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let s = lock(py, &self.inner, || poisoned(py))?;
        Ok(s.in_input_order(s.conversion()).into_pyarray(py))
    }

    /// (time s, steps, thermal energy J, reaction heat released J, surface losses J).
    fn state(&self, py: Python<'_>) -> PyResult<(f64, u64, f64, f64, f64)> {
        let s = lock(py, &self.inner, || poisoned(py))?;
        Ok((s.time, s.steps, s.energy(), s.released, s.lost))
    }

    /// The forward-Euler step allowed by Gershgorin's bound (s).
    fn gershgorin_dt(&self, py: Python<'_>) -> PyResult<f64> {
        Ok(lock(py, &self.inner, || poisoned(py))?.gershgorin_dt())
    }

    /// How the last implicit step solved `I - c A`: "banded_lu",
    /// "sparse_lu" or "bicgstab"; None before any implicit step.
    fn implicit_solver(&self, py: Python<'_>) -> PyResult<Option<&'static str>> {
        Ok(lock(py, &self.inner, || poisoned(py))?.implicit_solver())
    }
}
