//! The heat balance, equation (6) of the seed paper, in its physical sign:
//!
//! ```text
//!   rho c_p dT/dt = k lap(T) + q,      q = rho Q_r da/dt,   da/dt = k0 (1 - a)^n exp(-E / (R T))
//! ```
//!
//! (the paper prints `q - k lap(T)`: taken literally that is anti-diffusion,
//! an ill-posed problem that blows up). `lap` is the planar or axisymmetric
//! MSPH Laplacian (`T_rr + T_r / r + T_zz`, `2 T_rr + T_zz` on the axis).
//! Boundary conditions per particle: fixed temperature (Dirichlet particles
//! hold their initial value), insulated (nothing added: a free surface with
//! one-sided MSPH stencils), or convective/radiative loss
//! `-(A/V) [h_c (T - T_inf) + eps sigma (T^4 - T_inf^4)]` with A/V the particle's
//! exposed area per volume.
//!
//! Explicit forward Euler, with two safeguards: the reaction increment is
//! capped at the remaining reactant (conversion stays in [0, 1], the source
//! stays bounded), and the Arrhenius factor is evaluated as exp(-E/(R T)) with
//! T > 0 (it cannot overflow). Any non-finite temperature stops the run with
//! [`CoreError::Numerical`]. SI units: K, s, m, J/kg, W/(m K), J/mol.

use crate::banded::{self, BandedLu};
use crate::cloud::{broadcast, collect_indexed, first_index};
use crate::conduction::{Conduction, ConductionForm};
use crate::dissection::{self, SparseLu, Symbolic};
use crate::error::{CoreError, Result};
use crate::operators::StencilOptions;
use crate::rheology::GAS_CONSTANT;
use crate::spectrum::{self, Spectrum};
use rayon::prelude::*;
use std::sync::{Arc, OnceLock};

mod explicit;
mod groups;

/// Largest cloud a sparse factor of the implicit system is tried on: its
/// ordering and pattern cost ~0.05 s at 26k particles and grow as n log n,
/// its factorisation (~0.4 s there) as n^1.5 (see [`dissection`]), so the
/// work limit refuses 2D clouds of 21-neighbour stencils from ~55-68k
/// particles on (3D ones from a few thousand): above this, the ordering
/// would only be worked out to be refused.
pub const SPARSE_MAX: usize = 70_000;

/// Growth rate (relative to the Gershgorin radius of A) below which the
/// energy estimate counts an operator as having no growing mode: round-off
/// (the full check refuses from 1e-9 of the spectral radius).
const ENERGY_TOLERANCE: f64 = 1e-10;

/// The sparse factor's pattern, worked out once per solver: it depends on
/// the stencils alone, not on the step length.
#[derive(Debug, Clone)]
enum Pattern {
    /// not needed yet
    Unknown,
    /// too costly ([`dissection::worth_factoring`]): the steps iterate
    Refused,
    Ready(Arc<Symbolic>),
}

/// A step length must be finite and positive (a negative one would also
/// pass the implicit factor's dominance check trivially).
fn check_dt(dt: f64) -> Result<()> {
    if dt.is_finite() && dt > 0.0 {
        Ok(())
    } else {
        Err(CoreError::input(
            "dt",
            format!("value is {dt}; must be > 0"),
        ))
    }
}

/// A factor of the implicit steps' `I - c A`, reused while c stays.
#[derive(Debug, Clone)]
enum Factor {
    Banded(BandedLu),
    Sparse(SparseLu),
}

impl Factor {
    /// Overwrite `b` with the solution.
    fn solve(&self, b: &mut [f64]) {
        match self {
            Factor::Banded(lu) => lu.solve(b),
            Factor::Sparse(lu) => lu.solve(b),
        }
    }
}

/// Stefan-Boltzmann constant, W/(m^2 K^4).
pub const STEFAN_BOLTZMANN: f64 = 5.670_374_419e-8;

/// Arrhenius reaction kinetics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reaction {
    /// heat released per unit mass of reactant, J/kg
    pub heat: f64,
    /// pre-exponential factor k0, 1/s
    pub k0: f64,
    /// activation energy E, J/mol
    pub activation: f64,
    /// reaction order n >= 0
    pub order: f64,
}

/// Surface losses of the particles with a non-zero area per volume.
#[derive(Debug, Clone, PartialEq)]
pub struct Losses {
    /// convective coefficient h_c (1 or N values), W/(m^2 K)
    pub h_conv: Vec<f64>,
    /// emissivity in [0, 1] (1 or N values)
    pub emissivity: Vec<f64>,
    /// ambient temperature, K
    pub ambient: f64,
}

/// Everything that defines a heat problem on a particle cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct HeatSetup {
    /// flat row-major positions (N x dim), m
    pub points: Vec<f64>,
    pub dim: usize,
    /// smoothing length (1 or N values), m
    pub h: Vec<f64>,
    pub options: StencilOptions,
    pub form: ConductionForm,
    /// density (1 or N), kg/m^3
    pub rho: Vec<f64>,
    /// heat capacity (1 or N), J/(kg K)
    pub cp: Vec<f64>,
    /// conductivity (1 or N), W/(m K)
    pub conductivity: Vec<f64>,
    /// initial temperature (1 or N), K
    pub initial: Vec<f64>,
    /// initial conversion a in [0, 1] (1 or N); particles with a = 1 are inert
    pub conversion: Vec<f64>,
    pub reaction: Option<Reaction>,
    /// Dirichlet particles (empty: none)
    pub fixed: Vec<bool>,
    /// exposed area per volume (empty: none), 1/m
    pub area_per_volume: Vec<f64>,
    pub losses: Losses,
}

/// A heat problem being marched.
#[derive(Clone)]
pub struct HeatSolver {
    ops: Conduction,
    rho: Vec<f64>,
    cp: Vec<f64>,
    t: Vec<f64>,
    a: Vec<f64>,
    reaction: Option<Reaction>,
    fixed: Vec<bool>,
    area: Vec<f64>,
    h_conv: Vec<f64>,
    emissivity: Vec<f64>,
    ambient: f64,
    lap: Vec<f64>,
    /// 1 / (rho c_p) per particle, m^3 K / J
    inv_cap: Vec<f64>,
    /// largest |j - i| in the stencil pattern (decides the multi-step kernel)
    bandwidth: usize,
    /// internal particle k is input particle order[k] (None: the same order)
    order: Option<Vec<usize>>,
    /// the implicit steps' `I - c A` factored, for one c: None inside when
    /// it is not factored (too large, not diagonally dominant)
    direct: Option<(f64, Option<Factor>)>,
    /// the most particles a sparse (nested-dissection) factor is tried on
    sparse_max: usize,
    /// its pattern, once worked out
    pattern: Pattern,
    /// the energy estimate's bound on the growth rate (1/s), once worked
    /// out: None inside where it proves nothing ([`Self::energy_bound`])
    energy: OnceLock<Option<f64>>,
    /// scratch: the next temperatures (fused steps) and the multi-step halos
    t_next: Vec<f64>,
    halo: Vec<f64>,
    /// the multi-step kernel's row groups, built on its first pass from
    /// `ops` and `fixed` (neither changes after construction)
    groups: Option<groups::Groups>,
    /// scratch: SSP-RK3's stage temperatures and conversions
    stages: [Vec<f64>; 4],
    /// scratch: dT/dt and da/dt of the current stage
    rate_t: Vec<f64>,
    rate_a: Vec<f64>,
    /// measure of each particle: V_i, times r_i in the axisymmetric geometry
    /// (energies are then per radian)
    measure: Vec<f64>,
    /// total time marched, s
    pub time: f64,
    /// steps taken
    pub steps: u64,
    /// heat released by the reaction so far, J (per unit depth in 2D, per area in 1D)
    pub released: f64,
    /// heat lost through surfaces so far, J
    pub lost: f64,
}

fn per_particle(field: &str, v: &[f64], n: usize, positive: bool) -> Result<Vec<f64>> {
    broadcast(field, v, n, positive)
}

/// The internal order of a setup's particles (see [`HeatSolver::new`]), or
/// None where it is the input's own (or the input is malformed: the build
/// reports that). Axes by decreasing extent, the last axis first on a tie.
fn banded_order(setup: &HeatSetup) -> Option<Vec<usize>> {
    let d = setup.dim;
    let p = &setup.points;
    if d == 0 || !p.len().is_multiple_of(d) || first_index(p, |x| !x.is_finite()).is_some() {
        return None;
    }
    let n = p.len() / d;
    // every axis's extent, once (min and max: the same for any split);
    // in parallel blocks for a large cloud (1e7 points: ~0.1 s on one thread)
    let bounds = |pts: &[f64]| {
        let mut b = vec![(f64::INFINITY, f64::NEG_INFINITY); d];
        for q in pts.chunks_exact(d) {
            for (a, (lo, hi)) in b.iter_mut().enumerate() {
                (*lo, *hi) = (lo.min(q[a]), hi.max(q[a]));
            }
        }
        b
    };
    let merge = |x: Vec<(f64, f64)>, y: Vec<(f64, f64)>| {
        x.iter()
            .zip(&y)
            .map(|(a, b)| (a.0.min(b.0), a.1.max(b.1)))
            .collect()
    };
    let b = if n < crate::cloud::PARALLEL_MIN {
        bounds(p)
    } else {
        p.par_chunks(d * 4096)
            .map(bounds)
            .reduce(|| bounds(&[]), merge)
    };
    let extent: Vec<f64> = b.iter().map(|(lo, hi)| hi - lo).collect();
    let mut axes: Vec<usize> = (0..d).rev().collect();
    axes.sort_by(|&a, &b| extent[b].total_cmp(&extent[a])); // stable: ties keep the last axis first
    let key = |i: usize, j: usize| {
        axes.iter()
            .map(|&a| p[i * d + a].total_cmp(&p[j * d + a]))
            .find(|o| o.is_ne())
            .unwrap_or(std::cmp::Ordering::Equal)
    };
    let sorted = if n < crate::cloud::PARALLEL_MIN {
        (1..n).all(|i| key(i - 1, i).is_le())
    } else {
        (1..n).into_par_iter().all(|i| key(i - 1, i).is_le())
    };
    if sorted {
        return None;
    }
    let mut order: Vec<usize> = (0..n).collect();
    // stable (coincident points keep their order), so its result is unique:
    // the same for any thread count
    order.par_sort_by(|&i, &j| key(i, j));
    Some(order)
}

/// `setup` with its particles in `order` (per-particle fields of length N
/// permuted; single values kept).
fn permuted(setup: &HeatSetup, order: &[usize]) -> HeatSetup {
    let n = order.len();
    let d = setup.dim;
    let field = |v: &[f64]| -> Vec<f64> {
        if v.len() == n {
            order.iter().map(|&i| v[i]).collect()
        } else {
            v.to_vec()
        }
    };
    let mut out = setup.clone();
    out.points = order
        .iter()
        .flat_map(|&i| setup.points[i * d..(i + 1) * d].iter().copied())
        .collect();
    out.h = field(&setup.h);
    out.rho = field(&setup.rho);
    out.cp = field(&setup.cp);
    out.conductivity = field(&setup.conductivity);
    out.initial = field(&setup.initial);
    out.conversion = field(&setup.conversion);
    if setup.fixed.len() == n {
        out.fixed = order.iter().map(|&i| setup.fixed[i]).collect();
    }
    out.area_per_volume = field(&setup.area_per_volume);
    out.losses.h_conv = field(&setup.losses.h_conv);
    out.losses.emissivity = field(&setup.losses.emissivity);
    out
}

impl HeatSolver {
    /// Validate, build the Laplacian stencils, set the initial state.
    ///
    /// The particles are renumbered internally in bands along the cloud's
    /// longest axis (a stable sort by that coordinate, then the others, the
    /// last axis first on a tie: the identity for a square or tall lattice
    /// listed row by row, x fastest), so that every stencil row
    /// reaches only nearby rows: the neighbour search, the stencil build and
    /// each step then read memory in order, and the multi-step explicit pass
    /// and the banded implicit solve apply to any cloud, whatever order it is
    /// given in. [`Self::temperature`] and [`Self::conversion`] are in this
    /// internal order ([`Self::order`]); [`Self::in_input_order`] maps back,
    /// and every particle index in an error or a spectrum is the input's.
    pub fn new(setup: HeatSetup) -> Result<Self> {
        let Some(order) = banded_order(&setup) else {
            return Self::build(setup);
        };
        match Self::build(permuted(&setup, &order)) {
            Ok(mut solver) => {
                solver.order = Some(order);
                Ok(solver)
            }
            // the error with the input's indices (a field like conversion[i])
            Err(_) => Self::build(setup),
        }
    }

    /// The internal particle order, where it differs from the input's:
    /// internal particle k is input particle `order[k]`.
    pub fn order(&self) -> Option<&[usize]> {
        self.order.as_deref()
    }

    /// A per-particle field in internal order, in the input's order.
    pub fn in_input_order(&self, v: &[f64]) -> Vec<f64> {
        match &self.order {
            None => v.to_vec(),
            Some(order) => {
                let mut out = vec![0.0; v.len()];
                for (k, &i) in order.iter().enumerate() {
                    out[i] = v[k];
                }
                out
            }
        }
    }

    /// The input's index of internal particle k.
    fn input_index(&self, k: usize) -> usize {
        self.order.as_ref().map_or(k, |o| o[k])
    }

    fn build(setup: HeatSetup) -> Result<Self> {
        if setup.dim == 0
            || !setup.points.len().is_multiple_of(setup.dim)
            || setup.points.is_empty()
        {
            return Err(CoreError::input(
                "points",
                "expected a non-empty (N, dim) array",
            ));
        }
        let n = setup.points.len() / setup.dim;
        let rho = per_particle("rho", &setup.rho, n, true)?;
        let cp = per_particle("heat_capacity", &setup.cp, n, true)?;
        let k = per_particle("conductivity", &setup.conductivity, n, false)?;
        let t = per_particle("initial", &setup.initial, n, true)?;
        let a = per_particle("conversion", &setup.conversion, n, false)?;
        if let Some(i) = first_index(&a, |x| x > 1.0) {
            return Err(CoreError::input(
                format!("conversion[{i}]"),
                format!("value is {}; must be <= 1", a[i]),
            ));
        }
        if let Some(r) = setup.reaction {
            for (name, v, pos) in [
                ("reaction.heat", r.heat, false),
                ("reaction.k0", r.k0, true),
                ("reaction.activation_energy", r.activation, false),
                ("reaction.order", r.order, false),
            ] {
                if !(v.is_finite() && (v > 0.0 || (!pos && v == 0.0))) {
                    return Err(CoreError::input(
                        name,
                        format!(
                            "value is {v}; must be {} and finite",
                            if pos { "> 0" } else { ">= 0" }
                        ),
                    ));
                }
            }
        }
        let fixed = if setup.fixed.is_empty() {
            vec![false; n]
        } else {
            setup.fixed
        };
        if fixed.len() != n {
            return Err(CoreError::input(
                "fixed",
                format!("expected {n} flags, got {}", fixed.len()),
            ));
        }
        let area = if setup.area_per_volume.is_empty() {
            vec![0.0; n]
        } else {
            per_particle("area_per_volume", &setup.area_per_volume, n, false)?
        };
        let l = setup.losses;
        let h_conv = per_particle("losses.h_conv", &l.h_conv, n, false)?;
        let emissivity = per_particle("losses.emissivity", &l.emissivity, n, false)?;
        if let Some(i) = first_index(&emissivity, |e| e > 1.0) {
            return Err(CoreError::input(
                format!("losses.emissivity[{i}]"),
                format!("value is {}; must be in [0, 1]", emissivity[i]),
            ));
        }
        if !(l.ambient.is_finite() && l.ambient > 0.0) {
            return Err(CoreError::input(
                "losses.ambient",
                format!("value is {}", l.ambient),
            ));
        }
        // the stencils last: every cheap check first (and a renumbered
        // setup's error is reported by rebuilding in the input's order)
        let mut ops = Conduction::build(
            setup.form,
            &setup.points,
            setup.dim,
            &setup.h,
            &k,
            setup.options,
            // a fixed row is never read: not solving it is most of a
            // small cloud's build (one-sided stencils, the slow path)
            Some(&fixed),
        )?;
        // rows in index order: a lattice's interior rows then share one
        // shape, which the multi-step kernel runs four rows at a time
        // (every computation of the solver reads this one order)
        ops.neighbours.sort_rows(&mut ops.weights);
        let axi = setup.options.geometry == crate::operators::Geometry::Axisymmetric;
        let measure = collect_indexed(n, |i| {
            ops.volumes[i] * if axi { setup.points[2 * i] } else { 1.0 }
        });
        let inv_cap = collect_indexed(n, |i| 1.0 / (rho[i] * cp[i]));
        let bandwidth =
            crate::sparse::bandwidth(ops.neighbours.offsets(), ops.neighbours.indices());
        Ok(Self {
            measure,
            inv_cap,
            bandwidth,
            order: None,
            direct: None,
            sparse_max: SPARSE_MAX,
            pattern: Pattern::Unknown,
            energy: OnceLock::new(),
            t_next: Vec::new(),
            halo: Vec::new(),
            groups: None,
            stages: Default::default(),
            lap: vec![0.0; n],
            rate_t: vec![0.0; n],
            rate_a: vec![0.0; n],
            ops,
            rho,
            cp,
            t,
            a,
            reaction: setup.reaction,
            fixed,
            area,
            h_conv,
            emissivity,
            ambient: l.ambient,
            time: 0.0,
            steps: 0,
            released: 0.0,
            lost: 0.0,
        })
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True for an empty problem (never after `new`).
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Temperatures, K, in internal order ([`Self::order`]).
    pub fn temperature(&self) -> &[f64] {
        &self.t
    }

    /// Conversions a in [0, 1], in internal order ([`Self::order`]).
    pub fn conversion(&self) -> &[f64] {
        &self.a
    }

    /// The assembled conduction operator (for diagnostics), in internal order
    /// ([`Self::order`]). The rows of fixed particles are zero with the
    /// default and MSPH forms (never solved: no step reads them) and built
    /// as usual with the Brookshaw form.
    pub fn operators(&self) -> &Conduction {
        &self.ops
    }

    /// Thermal energy sum_i m_i rho_i c_p,i T_i, J (m_i: V_i, or r_i V_i per
    /// radian when axisymmetric). Conduction by an MSPH Laplacian is not
    /// exactly conservative, so the balance with `released - lost` has a residual.
    pub fn energy(&self) -> f64 {
        (0..self.len())
            .map(|i| self.measure[i] * self.rho[i] * self.cp[i] * self.t[i])
            .sum()
    }

    /// A forward-Euler step that is safe by Gershgorin's bound,
    /// `dt <= 2 / max_i (alpha_i sum_j |w_ij|)`, over free (not fixed) particles.
    /// Conservative for a dissipative operator; it cannot make an operator with
    /// growing modes stable (see the stability check of the integrators).
    pub fn gershgorin_dt(&self) -> f64 {
        let nb = &self.ops.neighbours;
        let mut worst = 0.0f64;
        for i in 0..self.len() {
            if self.fixed[i] {
                continue;
            }
            let (s, e) = (nb.offsets()[i], nb.offsets()[i + 1]);
            let row: f64 = self.ops.weights[s..e].iter().map(|w| w.abs()).sum();
            worst = worst.max(row / (self.rho[i] * self.cp[i]));
        }
        if worst > 0.0 {
            2.0 / worst
        } else {
            f64::INFINITY
        }
    }

    /// One forward-Euler step of `dt` seconds.
    pub fn step(&mut self, dt: f64) -> Result<()> {
        self.step_with(Integrator::ForwardEuler, dt)
    }

    /// Rates at state (t, a): dT/dt (K/s) and da/dt into the buffers; the
    /// reaction increment over `dt` is capped at the remaining reactant.
    /// Conduction is included when `conduction`. Returns (released, lost) in W.
    #[allow(clippy::too_many_arguments)] // the state, the step and three output buffers
    fn rates(
        &self,
        t: &[f64],
        a: &[f64],
        dt: f64,
        conduction: bool,
        lap: &mut [f64],
        dtemp: &mut [f64],
        da: &mut [f64],
    ) -> (f64, f64) {
        if conduction {
            crate::sparse::apply(&self.ops.neighbours, &self.ops.weights, t, lap);
        } else {
            lap.fill(0.0);
        }
        let amb = self.ambient;
        let (mut released, mut lost) = (0.0, 0.0);
        for i in 0..t.len() {
            dtemp[i] = 0.0;
            da[i] = 0.0;
            if self.fixed[i] {
                continue;
            }
            let ti = t[i];
            let mut q = lap[i]; // W/m^3
            if let Some(r) = self.reaction {
                let left = 1.0 - a[i];
                if left > 0.0 && ti > 0.0 {
                    let rate =
                        r.k0 * left.powf(r.order) * (-r.activation / (GAS_CONSTANT * ti)).exp();
                    da[i] = rate.min(left / dt);
                    let heat = self.rho[i] * r.heat * da[i];
                    q += heat;
                    released += heat * self.measure[i];
                }
            }
            if self.area[i] > 0.0 {
                let sink = self.area[i]
                    * (self.h_conv[i] * (ti - amb)
                        + self.emissivity[i] * STEFAN_BOLTZMANN * (ti.powi(4) - amb.powi(4)));
                q -= sink;
                lost += sink * self.measure[i];
            }
            dtemp[i] = q * self.inv_cap[i];
        }
        (released, lost)
    }

    fn check_finite(&self) -> Result<()> {
        match self.t.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
            Some(i) => Err(self.numerical(i)),
            None => Ok(()),
        }
    }

    /// One step of `dt` seconds with the given integrator (`dt` finite and
    /// positive, else an input error on "dt" and nothing changes).
    pub fn step_with(&mut self, integrator: Integrator, dt: f64) -> Result<()> {
        check_dt(dt)?;
        if integrator == Integrator::ForwardEuler {
            return self.fused_step(dt);
        }
        let n = self.t.len();
        // scratch kept between steps: no allocation per explicit step
        let mut lap = std::mem::take(&mut self.lap);
        let mut k1 = std::mem::take(&mut self.rate_t);
        let mut a1 = std::mem::take(&mut self.rate_a);
        let mut outcome = Ok(());
        match integrator {
            // returned above: forward Euler takes the fused step
            Integrator::ForwardEuler => {}
            Integrator::SspRk3 => {
                // Shu-Osher: u1 = u + dt L(u); u2 = 3/4 u + 1/4 (u1 + dt L(u1));
                // u3 = 1/3 u + 2/3 (u2 + dt L(u2)); stages in kept scratch
                let mut st = std::mem::take(&mut self.stages);
                for v in st.iter_mut() {
                    v.resize(n, 0.0);
                }
                let [t1, ac1, t2, ac2] = &mut st;
                let (t0, a0) = (&self.t, &self.a);
                let (r1, l1) = self.rates(t0, a0, dt, true, &mut lap, &mut k1, &mut a1);
                for i in 0..n {
                    t1[i] = t0[i] + dt * k1[i];
                    ac1[i] = (a0[i] + dt * a1[i]).min(1.0);
                }
                let (r2, l2) = self.rates(t1, ac1, dt, true, &mut lap, &mut k1, &mut a1);
                for i in 0..n {
                    t2[i] = 0.75 * t0[i] + 0.25 * (t1[i] + dt * k1[i]);
                    ac2[i] = (0.75 * a0[i] + 0.25 * (ac1[i] + dt * a1[i])).min(1.0);
                }
                let (r3, l3) = self.rates(t2, ac2, dt, true, &mut lap, &mut k1, &mut a1);
                for i in 0..n {
                    self.t[i] = self.t[i] / 3.0 + 2.0 / 3.0 * (t2[i] + dt * k1[i]);
                    self.a[i] = (self.a[i] / 3.0 + 2.0 / 3.0 * (ac2[i] + dt * a1[i])).min(1.0);
                }
                self.stages = st;
                self.released += dt * (r1 + r2 + 4.0 * r3) / 6.0;
                self.lost += dt * (l1 + l2 + 4.0 * l3) / 6.0;
            }
            Integrator::BackwardEuler | Integrator::CrankNicolson => {
                let theta = if integrator == Integrator::BackwardEuler {
                    1.0
                } else {
                    0.5
                };
                // sources explicit at t^n, conduction theta-implicit
                let (rel, lost) =
                    self.rates(&self.t, &self.a, dt, false, &mut lap, &mut k1, &mut a1);
                let mut rhs = vec![0.0; n];
                crate::sparse::apply(&self.ops.neighbours, &self.ops.weights, &self.t, &mut lap);
                for i in 0..n {
                    rhs[i] = if self.fixed[i] {
                        self.t[i]
                    } else {
                        self.t[i]
                            + dt * ((1.0 - theta) * lap[i] / (self.rho[i] * self.cp[i]) + k1[i])
                    };
                    self.a[i] = (self.a[i] + dt * a1[i]).min(1.0);
                }
                let c = theta * dt;
                self.factor_implicit(c);
                let solved = match &self.direct {
                    Some((_, Some(factor))) => {
                        factor.solve(&mut rhs);
                        Ok(rhs)
                    }
                    _ => self.solve_implicit(c, &rhs, self.t.clone()),
                };
                match solved {
                    Ok(t) => {
                        self.t = t;
                        self.released += rel * dt;
                        self.lost += lost * dt;
                    }
                    Err(e) => outcome = Err(e),
                }
            }
        }
        // the scratch goes back even when the solve failed (a later step reuses it)
        self.lap = lap;
        self.rate_t = k1;
        self.rate_a = a1;
        outcome?;
        self.time += dt;
        self.steps += 1;
        self.check_finite()
    }

    /// Particle i's own stencil weight (its diagonal) and the sum of |w| over
    /// its other neighbours, W/(m^3 K) per K.
    fn row_weights(&self, i: usize) -> (f64, f64) {
        let nb = &self.ops.neighbours;
        let (idx, w) = (nb.indices(), &self.ops.weights);
        let (mut own, mut others) = (0.0, 0.0);
        for k in nb.offsets()[i]..nb.offsets()[i + 1] {
            if idx[k] as usize == i {
                own += w[k];
            } else {
                others += w[k].abs();
            }
        }
        (own, others)
    }

    /// Whether every free row of `I - c A` is strictly diagonally dominant.
    fn dominant(&self, c: f64) -> bool {
        (0..self.t.len()).filter(|&i| !self.fixed[i]).all(|i| {
            let s = c / (self.rho[i] * self.cp[i]);
            let (own, others) = self.row_weights(i);
            (1.0 - s * own).abs() > s * others
        })
    }

    /// Factor `I - c A` (free rows; fixed rows are the identity) for the
    /// steps that follow, where every free row is strictly diagonally
    /// dominant (elimination without pivoting is then stable; true of the
    /// default M-matrix Laplacian for any c > 0), or where the energy
    /// estimate bounds the growth rate by delta with `c delta <= 1/2` (then
    /// `M (I - c A)` has a positive definite symmetric part, so every pivot
    /// of elimination without pivoting is nonzero: the quartic form at steps
    /// past dominance) and the factor then solves a test right-hand side to a
    /// relative residual of 1e-10 (else BiCGStab): as a banded LU where
    /// [`banded::worth_factoring`] says the band is small enough, else as a
    /// sparse LU on a nested-dissection order for up to [`SPARSE_MAX`]
    /// particles where [`dissection::worth_factoring`] accepts its fill.
    /// Fixed rules of the pattern alone (a run's path, and its bits, do not
    /// depend on how its steps are split into calls). Kept until c changes;
    /// the sparse pattern (or its refusal) is kept for every c.
    fn factor_implicit(&mut self, c: f64) {
        if matches!(self.direct, Some((k, _)) if k == c) {
            return;
        }
        let n = self.t.len();
        let bw = self.bandwidth;
        let dominant = self.dominant(c);
        let proven = !dominant && matches!(self.energy_bound(), Some(d) if c * d <= 0.5);
        let nb = &self.ops.neighbours;
        let (off, idx, w) = (nb.offsets(), nb.indices(), &self.ops.weights);
        let scale = |i: usize| c / (self.rho[i] * self.cp[i]);
        let fixed = &self.fixed;
        let row = |i: usize| {
            let (free, s) = (!fixed[i], scale(i));
            let entries = (off[i]..off[i + 1])
                .filter(move |_| free)
                .map(move |k| (idx[k] as usize, -s * w[k]));
            std::iter::once((i, 1.0)).chain(entries)
        };
        let mut pattern = std::mem::replace(&mut self.pattern, Pattern::Unknown);
        // the band where it is small (its contiguous elimination is quicker
        // than ordering the cloud up to its size limit), else the sparse factor
        let lu = if !(dominant || proven) {
            None
        } else if banded::worth_factoring(n, bw, bw) {
            BandedLu::factor(n, bw, bw, row).map(Factor::Banded)
        } else if n <= self.sparse_max {
            if matches!(pattern, Pattern::Unknown) {
                let sym = Symbolic::new(n, |i| row(i).map(|(j, _)| j));
                pattern = if dissection::worth_factoring(&sym) {
                    Pattern::Ready(Arc::new(sym))
                } else {
                    Pattern::Refused
                };
            }
            match &pattern {
                Pattern::Ready(sym) => SparseLu::factor(Arc::clone(sym), row).map(Factor::Sparse),
                _ => None,
            }
        } else {
            None
        };
        // past dominance, a factor is kept only if it solves a test system
        let lu = lu.filter(|f| !proven || self.factor_solves(c, f));
        self.pattern = pattern;
        self.direct = Some((c, lu));
    }

    /// Whether `f` solves `(I - c A) x = b` for a fixed test `b` (entries
    /// 1..2, all rows) to a relative residual (2-norm) of 1e-10.
    fn factor_solves(&self, c: f64, f: &Factor) -> bool {
        let n = self.t.len();
        let b: Vec<f64> = (0..n).map(|i| 1.0 + (i % 7) as f64 / 7.0).collect();
        let mut x = b.clone();
        f.solve(&mut x);
        let mut lx = vec![0.0; n];
        crate::sparse::apply(&self.ops.neighbours, &self.ops.weights, &x, &mut lx);
        let (mut res, mut norm) = (0.0, 0.0);
        for i in 0..n {
            let mut ax = x[i];
            if !self.fixed[i] {
                ax -= c / (self.rho[i] * self.cp[i]) * lx[i];
            }
            res += (b[i] - ax) * (b[i] - ax);
            norm += b[i] * b[i];
        }
        res.is_finite() && res.sqrt() <= 1e-10 * norm.sqrt()
    }

    /// The energy estimate's bound on the growth rate of A (1/s): the
    /// tolerance [`ENERGY_TOLERANCE`] times the Gershgorin radius where
    /// [`Self::energy_excluded`] proves it, else None. Worked out once (the
    /// operator is fixed for the solver's life).
    fn energy_bound(&self) -> Option<f64> {
        *self.energy.get_or_init(|| {
            let (scaled, free) = self.scaled_operator();
            let (_, radius) = spectrum::gershgorin(&self.ops.neighbours, &scaled, &free);
            let delta = ENERGY_TOLERANCE * radius;
            (radius.is_finite() && self.energy_excluded(delta)).then_some(delta)
        })
    }

    /// How the last implicit step solved `I - c A` (see
    /// [`Self::factor_implicit`]): "banded_lu", "sparse_lu" or "bicgstab";
    /// None before any implicit step.
    pub fn implicit_solver(&self) -> Option<&'static str> {
        self.direct.as_ref().map(|(_, f)| match f {
            Some(Factor::Banded(_)) => "banded_lu",
            Some(Factor::Sparse(_)) => "sparse_lu",
            None => "bicgstab",
        })
    }

    /// (I - c A) x = rhs on free rows, x = rhs on fixed rows, A = C / (rho c_p),
    /// by Jacobi-preconditioned BiCGStab to a relative residual of 1e-12.
    /// The mat-vecs and vector updates run in parallel (for more than
    /// [`sparse::BLOCK`] particles) and the dot products add fixed blocks in
    /// order: the same bits for any thread count.
    fn solve_implicit(&self, c: f64, rhs: &[f64], mut x: Vec<f64>) -> Result<Vec<f64>> {
        use crate::sparse::{self, dot, update};
        let n = rhs.len();
        let nb = &self.ops.neighbours;
        let w = &self.ops.weights;
        // c / (rho c_p) per free row; fixed rows are x_i = rhs_i
        let scale: Vec<f64> = (0..n)
            .map(|i| {
                if self.fixed[i] {
                    0.0
                } else {
                    c / (self.rho[i] * self.cp[i])
                }
            })
            .collect();
        let mut diag = vec![1.0; n];
        update(&mut diag, |i, d| d - scale[i] * self.row_weights(i).0);
        let mut lap = vec![0.0; n];
        let fixed = &self.fixed;
        let mut apply = |v: &[f64], out: &mut [f64]| {
            sparse::apply(nb, w, v, &mut lap);
            let lap = &lap;
            update(out, |i, _| {
                if fixed[i] {
                    v[i]
                } else {
                    v[i] - scale[i] * lap[i]
                }
            });
        };
        let bnorm = dot(rhs, rhs).sqrt().max(1e-300);
        let mut r = vec![0.0; n];
        apply(&x, &mut r);
        update(&mut r, |i, ax| rhs[i] - ax);
        let mut r0 = r.clone();
        let (mut rho, mut alpha, mut omega) = (1.0, 1.0, 1.0);
        let (mut v, mut p) = (vec![0.0; n], vec![0.0; n]);
        let (mut y, mut z, mut s, mut t) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for _ in 0..2000 {
            let rnorm = dot(&r, &r).sqrt();
            if rnorm <= 1e-12 * bnorm {
                return Ok(x);
            }
            let rho_new = dot(&r0, &r);
            // breakdown (the shadow residual has become orthogonal to r, or
            // the last step stalled): restart with the current residual as
            // the shadow, from the current x
            if !(rho_new.abs() > 1e-14 * dot(&r0, &r0).sqrt() * rnorm) || omega == 0.0 {
                r0.copy_from_slice(&r);
                (rho, alpha, omega) = (1.0, 1.0, 1.0);
                v.fill(0.0);
                p.fill(0.0);
                continue;
            }
            let beta = (rho_new / rho) * (alpha / omega);
            rho = rho_new;
            update(&mut p, |i, pi| r[i] + beta * (pi - omega * v[i]));
            update(&mut y, |i, _| p[i] / diag[i]);
            apply(&y, &mut v);
            alpha = rho / dot(&r0, &v);
            update(&mut s, |i, _| r[i] - alpha * v[i]);
            update(&mut z, |i, _| s[i] / diag[i]);
            apply(&z, &mut t);
            let tt = dot(&t, &t);
            omega = if tt > 0.0 { dot(&t, &s) / tt } else { 0.0 };
            update(&mut x, |i, xi| xi + (alpha * y[i] + omega * z[i]));
            update(&mut r, |i, _| s[i] - omega * t[i]);
            if !alpha.is_finite() || !omega.is_finite() {
                break;
            }
        }
        if dot(&r, &r).sqrt() <= 1e-9 * bnorm {
            return Ok(x);
        }
        Err(CoreError::Numerical {
            step: self.steps,
            time: self.time,
            particle: 0,
            field: "implicit solve (BiCGStab did not converge)".into(),
            value: dot(&r, &r).sqrt() / bnorm,
        })
    }

    /// Spectrum of the conduction operator per unit heat capacity,
    /// A = C / (rho c_p), over the free particles.
    /// Particle indices (`mode_particles`) are the input's.
    pub fn spectrum(&self) -> Spectrum {
        let (scaled, free) = self.scaled_operator();
        let mut s = spectrum::estimate(&self.ops.neighbours, &scaled, &free);
        for p in s.mode_particles.iter_mut() {
            *p = self.input_index(*p);
        }
        s
    }

    /// A = C / (rho c_p) as weights over the neighbour list, and the free mask.
    fn scaled_operator(&self) -> (Vec<f64>, Vec<bool>) {
        let nb = &self.ops.neighbours;
        let mut scaled = self.ops.weights.clone();
        for i in 0..self.t.len() {
            for k in nb.offsets()[i]..nb.offsets()[i + 1] {
                scaled[k] /= self.rho[i] * self.cp[i];
            }
        }
        (scaled, self.fixed.iter().map(|f| !f).collect())
    }

    /// Whether Gershgorin's theorem alone proves that A has no growing mode:
    /// every free row has `a_ii + sum_{j != i} |a_ij| <= 1e-12 max_i sum_j |a_ij|`
    /// (0 up to round-off for an M-matrix stencil, the default Laplacian).
    /// O(nnz): an implicit integrator (A-stable) needs nothing more, so it
    /// skips the Arnoldi estimate of [`Self::check_stability`] (a 120-vector
    /// Krylov basis and a Schur decomposition: tens of ms on small clouds).
    /// `false` is no verdict: the full check decides.
    ///
    /// Where the bound does not suffice (a stencil with negative off-diagonal
    /// weights, the quartic form) an energy estimate is tried on clouds
    /// whose band is small enough to factor ([`Self::energy_excluded`]).
    pub fn growth_excluded(&self) -> bool {
        let (scaled, free) = self.scaled_operator();
        let (real, radius) = spectrum::gershgorin(&self.ops.neighbours, &scaled, &free);
        if !radius.is_finite() {
            return false;
        }
        real <= 1e-12 * radius || self.energy_bound().is_some()
    }

    /// Whether the energy `E = sum_i m_i T_i^2` (free particles, `m_i = rho_i
    /// c_p,i mu_i`, `mu_i` the particle's measure, on the axis `V_i sqrt(V_i) / 8`,
    /// the ring of half a spacing round it) proves that every eigenvalue of A
    /// has `Re(lambda) < delta` (1/s): true when `delta M - (M A + A^T M) / 2`
    /// is positive definite (then `Re(v* M A v) < delta v* M v` for every v),
    /// shown by its band factor's pivots all being positive (a symmetric
    /// matrix is positive definite iff elimination without pivoting meets only
    /// positive pivots). `M A = diag(mu) C`, so the test reads the conduction
    /// weights C directly. False (no verdict) where the band is too wide to
    /// factor ([`banded::worth_factoring`]) or a pivot is not positive.
    /// Serial; `n b^2` multiply-adds (b: the bandwidth), the cost of one banded
    /// implicit factor. Any positive weights would do; these fail on clouds
    /// without a fixed particle unless `mu` is a left null vector of C (the
    /// constant mode is then not damped in this norm): those go to the full check.
    pub fn energy_excluded(&self, delta: f64) -> bool {
        let n = self.t.len();
        let bw = self.bandwidth;
        if !(delta >= 0.0) || !banded::worth_factoring(n, bw, bw) {
            return false;
        }
        let nb = &self.ops.neighbours;
        let (off, idx, w) = (nb.offsets(), nb.indices(), &self.ops.weights);
        let mu: Vec<f64> = (0..n)
            .map(|i| {
                let m = self.measure[i];
                if m > 0.0 {
                    m
                } else {
                    let v = self.ops.volumes[i];
                    v * v.sqrt() / 8.0
                }
            })
            .collect();
        if mu.iter().any(|m| !(m.is_finite() && *m > 0.0)) {
            return false;
        }
        // the transposed entries, by row: (row j) <- (i, -mu_i C_ij / 2)
        let mut counts = vec![0usize; n + 1];
        for i in 0..n {
            if self.fixed[i] {
                continue;
            }
            for &j in &idx[off[i]..off[i + 1]] {
                counts[j as usize + 1] += 1;
            }
        }
        for j in 0..n {
            counts[j + 1] += counts[j];
        }
        let mut fill = counts.clone();
        let mut transposed = vec![(0usize, 0.0f64); counts[n]];
        for i in 0..n {
            if self.fixed[i] {
                continue;
            }
            for k in off[i]..off[i + 1] {
                let j = idx[k] as usize;
                transposed[fill[j]] = (i, -0.5 * mu[i] * w[k]);
                fill[j] += 1;
            }
        }
        let fixed = &self.fixed;
        let (mu, transposed, counts) = (&mu, &transposed, &counts);
        let row = |i: usize| {
            let free = !fixed[i];
            let diagonal = if free {
                delta * mu[i] * self.rho[i] * self.cp[i]
            } else {
                1.0 // a fixed particle's row and column are left out: identity
            };
            let own = (off[i]..off[i + 1])
                .filter(move |&k| free && !fixed[idx[k] as usize])
                .map(move |k| (idx[k] as usize, -0.5 * mu[i] * w[k]));
            let theirs = transposed[counts[i]..counts[i + 1]]
                .iter()
                .copied()
                .filter(move |_| free);
            std::iter::once((i, diagonal)).chain(own).chain(theirs)
        };
        match BandedLu::factor(n, bw, bw, row) {
            Some(lu) => lu.pivots().all(|p| p > 0.0),
            None => false,
        }
    }

    /// Refuse an operator with a growing mode; otherwise return the spectrum
    /// (its `stable_dt` is the largest forward-Euler step).
    pub fn check_stability(&self, h_mean: f64, dim: usize) -> Result<Spectrum> {
        let s = self.spectrum();
        if !(s.spectral_radius.is_finite() && s.max_real.is_finite()) {
            return Err(CoreError::input(
                "conductivity",
                format!(
                    "the conduction operator's spectrum cannot be estimated in f64 (Gershgorin \
                     radius {:e} 1/s: k / (rho c_p h^2) is out of range): rescale the problem",
                    s.real_bound.abs().max(s.spectral_radius)
                ),
            ));
        }
        if s.max_real > 1e-9 * s.spectral_radius.max(1e-300) {
            let v: f64 = self.ops.volumes.iter().sum::<f64>() / self.ops.volumes.len() as f64;
            return Err(CoreError::UnstableOperator {
                h_over_dx: h_mean / v.powf(1.0 / dim as f64),
                growth_rate: s.max_real,
                particles: s.mode_particles.clone(),
            });
        }
        Ok(s)
    }
}

/// Time integrators of the heat balance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Integrator {
    /// explicit, first order (the paper's)
    ForwardEuler,
    /// explicit strong-stability-preserving Runge-Kutta, third order (Shu-Osher)
    SspRk3,
    /// implicit, first order, L-stable (conduction implicit, sources explicit)
    BackwardEuler,
    /// implicit, second order, A-stable (conduction implicit, sources explicit)
    CrankNicolson,
}

impl Integrator {
    /// Parse the Python-facing name.
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "forward_euler" => Ok(Self::ForwardEuler),
            "ssp_rk3" => Ok(Self::SspRk3),
            "backward_euler" => Ok(Self::BackwardEuler),
            "crank_nicolson" => Ok(Self::CrankNicolson),
            other => Err(CoreError::input(
                "integrator",
                format!(
                    "unknown integrator {other:?}; expected \"forward_euler\", \"ssp_rk3\", \
                     \"backward_euler\" or \"crank_nicolson\""
                ),
            )),
        }
    }

    /// True for the explicit schemes (bounded by the stable step).
    pub fn is_explicit(self) -> bool {
        matches!(self, Self::ForwardEuler | Self::SspRk3)
    }

    /// The explicit stability limit relative to forward Euler's
    /// (SSP-RK3's region contains forward Euler's, CFL coefficient 1).
    pub fn explicit_factor(self) -> f64 {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::operators::Geometry;

    /// The largest |a_i - b_i|.
    fn max_diff(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
    }

    /// A side x side lattice on the unit square, rim held fixed, density
    /// varying across it (so c / (rho c_p) differs from row to row).
    #[test]
    fn the_energy_estimate_proves_quartic_stencils_stable() {
        for geometry in [Geometry::Planar, Geometry::Axisymmetric] {
            let s = lattice_solver_of(13, ConductionForm::Quartic, 1.6, geometry);
            let (scaled, free) = s.scaled_operator();
            let (real, radius) = spectrum::gershgorin(&s.ops.neighbours, &scaled, &free);
            // Gershgorin alone cannot tell (negative off-diagonal weights) ...
            assert!(real > 1e-3 * radius, "{geometry:?}: {real:e} vs {radius:e}");
            // ... the energy estimate can, and the spectrum agrees
            assert!(s.energy_excluded(0.0), "{geometry:?}");
            assert!(s.growth_excluded(), "{geometry:?}");
            let spectrum = s.check_stability(1.6 / 12.0, 2).unwrap();
            assert!(
                spectrum.max_real < 0.0,
                "{geometry:?}: {}",
                spectrum.max_real
            );
        }
        // the M-matrix default passes it too
        assert!(lattice_solver(9).energy_excluded(0.0));
    }

    #[test]
    fn past_dominance_the_energy_estimate_keeps_the_direct_factor() {
        for geometry in [Geometry::Planar, Geometry::Axisymmetric] {
            let mut s = lattice_solver_of(17, ConductionForm::Quartic, 1.6, geometry);
            let n = s.t.len();
            let dx2 = 1.0 / 256.0;
            // c = 4 dx^2 (rho >= 1): quartic rows are no longer dominant
            let c = 4.0 * dx2;
            assert!(!s.dominant(c), "{geometry:?}");
            s.factor_implicit(c);
            let Some((_, Some(lu @ Factor::Banded(_)))) = &s.direct else {
                panic!("{geometry:?}: the proven system should be factored");
            };
            let rhs: Vec<f64> = (0..n).map(|i| 1.0 + (i as f64 * 0.7).cos()).collect();
            let mut direct = rhs.clone();
            lu.solve(&mut direct);
            let iterative = s.solve_implicit(c, &rhs, rhs.clone()).unwrap();
            let scale = direct.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let diff = max_diff(&direct, &iterative);
            assert!(diff <= 1e-9 * scale, "{geometry:?}: {diff:e}");
            assert_eq!(s.implicit_solver(), Some("banded_lu"));
        }
        // a growing operator is proven nothing: not factored past dominance
        let mut s = lattice_solver_of(9, ConductionForm::Quartic, 1.6, Geometry::Planar);
        s.ops.weights.iter_mut().for_each(|w| *w = -*w);
        s.factor_implicit(0.05);
        assert_eq!(s.implicit_solver(), Some("bicgstab"));
    }

    #[test]
    fn the_energy_estimate_refuses_a_growing_operator() {
        let mut s = lattice_solver_of(9, ConductionForm::Quartic, 1.6, Geometry::Planar);
        s.ops.weights.iter_mut().for_each(|w| *w = -*w);
        assert!(!s.energy_excluded(0.0));
        assert!(!s.growth_excluded());
        assert!(s.check_stability(1.6 / 8.0, 2).is_err());
        // nor can it be asked for a negative or NaN margin
        let s = lattice_solver(9);
        assert!(!s.energy_excluded(-1.0) && !s.energy_excluded(f64::NAN));
    }

    fn lattice_solver(side: usize) -> HeatSolver {
        lattice_solver_of(side, ConductionForm::Positive, 1.2, Geometry::Planar)
    }

    /// A side x side lattice on the unit square, its rim fixed, variable rho;
    /// h = `ratio` dx.
    fn lattice_solver_of(
        side: usize,
        form: ConductionForm,
        ratio: f64,
        geometry: Geometry,
    ) -> HeatSolver {
        let dx = 1.0 / (side - 1) as f64;
        let mut points = Vec::new();
        for j in 0..side {
            for i in 0..side {
                points.extend([i as f64 * dx, j as f64 * dx]);
            }
        }
        let n = side * side;
        let rim = |k: usize| {
            let (i, j) = (k % side, k / side);
            i == 0 || j == 0 || i == side - 1 || j == side - 1
        };
        let mut setup = setup_of(points.clone(), 2);
        setup.h = vec![ratio * dx];
        setup.form = form;
        setup.options.geometry = geometry;
        setup.rho = (0..n).map(|k| 1.0 + points[2 * k]).collect();
        setup.initial = (0..n)
            .map(|k| 1.0 + (3.0 * points[2 * k + 1]).sin())
            .collect();
        setup.fixed = (0..n).map(rim).collect();
        HeatSolver::new(setup).unwrap()
    }

    fn setup_of(points: Vec<f64>, dim: usize) -> HeatSetup {
        HeatSetup {
            points,
            dim,
            h: vec![0.1],
            options: StencilOptions::default(),
            form: ConductionForm::Positive,
            rho: vec![1.0],
            cp: vec![1.0],
            conductivity: vec![1.0],
            initial: vec![1.0],
            conversion: vec![1.0],
            reaction: None,
            fixed: vec![],
            area_per_volume: vec![],
            losses: Losses {
                h_conv: vec![0.0],
                emissivity: vec![0.0],
                ambient: 300.0,
            },
        }
    }

    #[test]
    fn the_internal_order_bands_the_longest_axis() {
        // a 2 x 3 lattice listed row by row (x fastest): already in order
        let rows = vec![0., 0., 1., 0., 0., 1., 1., 1., 0., 2., 1., 2.];
        assert_eq!(banded_order(&setup_of(rows, 2)), None);
        // a 3 x 2 lattice listed row by row: renumbered column by column,
        // along x, its long axis (a narrower band: 2 per column, not 3 per row)
        let rows = vec![0., 0., 1., 0., 2., 0., 0., 1., 1., 1., 2., 1.];
        assert_eq!(
            banded_order(&setup_of(rows, 2)),
            Some(vec![0, 3, 1, 4, 2, 5])
        );
        // a square one listed row by row: ties put the last axis first
        let square = vec![0., 0., 1., 0., 0., 1., 1., 1.];
        assert_eq!(banded_order(&setup_of(square, 2)), None);
        // a tall 2 x 4 lattice listed column by column: rows along y, the long axis
        let cols = vec![
            0., 0., 0., 1., 0., 2., 0., 3., 1., 0., 1., 1., 1., 2., 1., 3.,
        ];
        assert_eq!(
            banded_order(&setup_of(cols, 2)),
            Some(vec![0, 4, 1, 5, 2, 6, 3, 7])
        );
        // a wide 4 x 2 lattice listed column by column: bands along x
        let wide = vec![
            0., 0., 0., 1., 1., 0., 1., 1., 2., 0., 2., 1., 3., 0., 3., 1.,
        ];
        assert_eq!(banded_order(&setup_of(wide, 2)), None);
        // 1D: sorted by x; coincident points keep their order
        let x = vec![0.3, 0.1, 0.2, 0.1];
        assert_eq!(banded_order(&setup_of(x, 1)), Some(vec![1, 3, 2, 0]));
        // per-particle fields follow their particles
        let mut s = setup_of(vec![0.3, 0.1, 0.2], 1);
        s.initial = vec![3.0, 1.0, 2.0];
        s.fixed = vec![true, false, false];
        let p = permuted(&s, &banded_order(&s).unwrap());
        assert_eq!(p.points, vec![0.1, 0.2, 0.3]);
        assert_eq!(p.initial, vec![1.0, 2.0, 3.0]);
        assert_eq!(p.fixed, vec![false, false, true]);
        assert_eq!(p.rho, vec![1.0]);
    }

    /// A cloud past the parallel threshold (a 240 x 150 lattice, 36000
    /// points, shuffled by a fixed permutation; a few coincident pairs):
    /// its order is the stable sort's by the long axis, then the other,
    /// whatever the thread count; listed that way it needs none.
    #[test]
    fn a_large_cloud_is_ordered_as_the_serial_stable_sort_orders_it() {
        let (nx, ny) = (240usize, 150usize);
        let n = nx * ny;
        let mut pts = Vec::with_capacity(2 * n);
        for k in 0..n {
            let m = (k * 7919 + 13) % n; // 7919 is prime to n: a permutation
            let (i, j) = (m % nx, m / nx);
            // every 1000th point sits on its successor's x: ties in the key
            let x = if m % 1000 == 0 { i + 1 } else { i };
            pts.extend([x as f64 * 0.1, j as f64 * 0.1]);
        }
        let key = |a: usize, b: usize| {
            pts[2 * a]
                .total_cmp(&pts[2 * b])
                .then(pts[2 * a + 1].total_cmp(&pts[2 * b + 1]))
        };
        let mut serial: Vec<usize> = (0..n).collect();
        serial.sort_by(|&a, &b| key(a, b));
        for threads in [1, 2, 3] {
            let got =
                crate::sparse::on_threads(threads, || banded_order(&setup_of(pts.clone(), 2)));
            assert_eq!(got.as_deref(), Some(&serial[..]), "{threads} threads");
        }
        let sorted: Vec<f64> = serial
            .iter()
            .flat_map(|&k| [pts[2 * k], pts[2 * k + 1]])
            .collect();
        assert_eq!(
            crate::sparse::on_threads(2, || banded_order(&setup_of(sorted, 2))),
            None
        );
    }

    #[test]
    fn banded_sparse_and_iterative_implicit_solves_agree() {
        let mut s = lattice_solver(17);
        let n = s.t.len();
        // c far beyond the explicit limit (dx^2 / 4 ~ 1e-3): a stiff system
        for c in [1e-4, 0.05] {
            s.factor_implicit(c);
            let Some((_, Some(lu))) = &s.direct else {
                panic!("c = {c}: a small M-matrix system should be factored");
            };
            let rhs: Vec<f64> = (0..n).map(|i| 1.0 + (i as f64 * 0.7).cos()).collect();
            let mut direct = rhs.clone();
            lu.solve(&mut direct);
            let iterative = s.solve_implicit(c, &rhs, rhs.clone()).unwrap();
            // and the sparse factor of the same system
            let mut wide = s.clone();
            (wide.bandwidth, wide.direct) = (usize::MAX / 4, None);
            wide.factor_implicit(c);
            let Some((_, Some(sparse @ Factor::Sparse(_)))) = &wide.direct else {
                panic!("c = {c}: a wide band should take the sparse factor");
            };
            let mut by_sparse = rhs.clone();
            sparse.solve(&mut by_sparse);
            let scale = direct.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let diff = max_diff(&direct, &iterative);
            assert!(diff <= 1e-10 * scale, "c = {c}: {diff:e}");
            let diff = max_diff(&direct, &by_sparse);
            assert!(diff <= 1e-12 * scale, "c = {c}: sparse {diff:e}");
            // fixed rows are x = rhs exactly
            assert!((0..n).filter(|&i| s.fixed[i]).all(|i| direct[i] == rhs[i]));
        }
        // a growing-mode operator is not factored: its rows are not dominant
        let mut s = lattice_solver(9);
        s.ops.weights.iter_mut().for_each(|w| *w = -*w);
        s.factor_implicit(0.05);
        assert!(matches!(s.direct, Some((_, None))));
    }

    #[test]
    fn crank_nicolson_steps_use_the_factor_and_match_bicgstab() {
        let mut direct = lattice_solver(13);
        let mut iterative = direct.clone();
        for _ in 0..5 {
            direct.step_with(Integrator::CrankNicolson, 0.01).unwrap();
        }
        assert!(matches!(direct.direct, Some((c, Some(_))) if c == 0.005));
        assert!(matches!(direct.direct, Some((_, Some(Factor::Banded(_))))));
        // the same steps through the sparse factor (a band the size rule
        // refuses) and through BiCGStab (no sparse factor either)
        let mut sparse = iterative.clone();
        sparse.bandwidth = usize::MAX / 4;
        iterative.bandwidth = usize::MAX / 4;
        iterative.sparse_max = 0;
        for _ in 0..5 {
            sparse.step_with(Integrator::CrankNicolson, 0.01).unwrap();
            iterative
                .step_with(Integrator::CrankNicolson, 0.01)
                .unwrap();
        }
        assert!(matches!(sparse.direct, Some((_, Some(Factor::Sparse(_))))));
        assert!(matches!(iterative.direct, Some((_, None))));
        for other in [&sparse, &iterative] {
            let diff = max_diff(&direct.t, &other.t);
            assert!(diff <= 1e-10, "{diff:e}");
        }
    }

    /// A cloud past the band's size rule (64 x 64 particles: n b^2 ~ 7e7)
    /// takes the sparse factor by itself, and its Crank-Nicolson steps
    /// match BiCGStab's.
    #[test]
    fn mid_size_clouds_take_the_sparse_factor() {
        let mut sparse = lattice_solver(64);
        let mut iterative = sparse.clone();
        iterative.sparse_max = 0;
        for _ in 0..3 {
            sparse.step_with(Integrator::CrankNicolson, 2e-3).unwrap();
            iterative
                .step_with(Integrator::CrankNicolson, 2e-3)
                .unwrap();
        }
        assert!(matches!(sparse.direct, Some((_, Some(Factor::Sparse(_))))));
        assert!(matches!(iterative.direct, Some((_, None))));
        let diff = max_diff(&sparse.t, &iterative.t);
        assert!(diff <= 1e-10, "{diff:e}");
    }

    /// A step length that is not finite and positive is an input error on
    /// "dt", whatever the integrator and path, and changes nothing.
    #[test]
    fn bad_step_lengths_are_input_errors() {
        let mut s = lattice_solver(9);
        let before = s.t.clone();
        for dt in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
            for integ in [
                Integrator::ForwardEuler,
                Integrator::SspRk3,
                Integrator::BackwardEuler,
                Integrator::CrankNicolson,
            ] {
                for result in [s.step_with(integ, dt), s.advance(integ, dt, 3)] {
                    assert!(
                        matches!(&result, Err(CoreError::Input { field, .. }) if field == "dt"),
                        "{integ:?} dt = {dt}: {result:?}"
                    );
                }
            }
        }
        assert_eq!(
            (s.steps, s.t == before, s.direct.is_none()),
            (0, true, true)
        );
    }

    /// A refused pattern is not worked out again for a new step length: the
    /// steps iterate at once (the refusal is a rule of the stencils alone).
    #[test]
    fn a_refused_pattern_is_remembered() {
        let mut s = lattice_solver(15);
        s.bandwidth = usize::MAX / 4;
        s.factor_implicit(0.01);
        assert!(matches!(s.pattern, Pattern::Ready(_)));
        s.pattern = Pattern::Refused; // as the work or storage limit would set it
        s.factor_implicit(0.02);
        assert_eq!(s.implicit_solver(), Some("bicgstab"));
        assert!(matches!(s.pattern, Pattern::Refused));
    }

    /// A new c refactors on the kept pattern: the same solution as a factor
    /// made from scratch, bit for bit.
    #[test]
    fn the_sparse_pattern_is_reused_for_a_new_step() {
        let mut s = lattice_solver(15);
        s.bandwidth = usize::MAX / 4;
        let mut fresh = s.clone();
        s.factor_implicit(0.01);
        s.factor_implicit(0.02);
        fresh.factor_implicit(0.02);
        let rhs: Vec<f64> = (0..s.t.len())
            .map(|i| 1.0 + (i as f64 * 0.3).sin())
            .collect();
        let (mut a, mut b) = (rhs.clone(), rhs);
        let (Some((_, Some(fa))), Some((_, Some(fb)))) = (&s.direct, &fresh.direct) else {
            panic!("both factored");
        };
        assert!(matches!(fa, Factor::Sparse(_)));
        fa.solve(&mut a);
        fb.solve(&mut b);
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
    }
}
