//! The centrifugal settling run (the seed paper's model): molten particles of
//! each material move radially by equation (7) in a uniform prescribed
//! temperature history; their velocity (10) and radial velocity gradient (11)
//! are MSPH reconstructions; positions advance with the scene's integrator.
//!
//! Each (material, size) group is its own MSPH cloud: equation (7) defines a
//! different field V(R) = k(T) (omega^2 R + g) for each group, linear in R, so
//! an order-1 stencil reproduces it (and its gradient k omega^2) to round-off.
//! Mixing groups would smooth across a jump. Static (solid) particles such as
//! the TiC pellet take part in nothing but the output.
//!
//! A particle whose material falls below its solidus is arrested (velocity 0)
//! and stays so; one that reaches the boundary radius stops there.

use crate::error::{CoreError, Result};
use crate::heat::HeatSolver;
use crate::kernel::Kernel;
use crate::kernel::KernelKind;
use crate::operators::{IllConditionedPolicy, StencilOptions, Stencils};
use crate::rheology::ViscosityLaw;
use crate::settling::{self, PositionIntegrator};
use crate::temperature::History;

/// Where the particles' temperatures come from.
pub enum TemperatureModel {
    /// a uniform history T(t): no heat equation at all
    Prescribed(History),
    /// the heat balance solved on a thermal particle cloud (2D points r, z);
    /// each moving particle takes the Shepard interpolation of the thermal
    /// cloud's temperature within 2 h_i of it. The heat solver takes one step
    /// of `heat_every * dt` every `heat_every` settling steps.
    Solved {
        solver: Box<HeatSolver>,
        /// the thermal cloud's points in the order they were given to the
        /// solver (its setup's; the solver may number them differently
        /// inside, see [`HeatSolver::order`])
        points: Vec<[f64; 2]>,
        heat_every: u64,
    },
}

/// One material as the run needs it (SI units).
#[derive(Debug, Clone, PartialEq)]
pub struct MaterialSpec {
    /// particle density rho_o, kg/m^3
    pub rho_particle: f64,
    /// melt density rho_m, kg/m^3
    pub rho_melt: f64,
    /// solidus temperature, K
    pub solidus: f64,
    /// `None`: a solid that never moves (e.g. the TiC pellet)
    pub viscosity: Option<ViscosityLaw>,
}

/// Everything a settling run needs; validated by [`Simulation::new`].
pub struct SettlingScene {
    /// radial position r_i, m
    pub r: Vec<f64>,
    /// axial position z_i, m
    pub z: Vec<f64>,
    /// particle diameter d_i, m
    pub diameter: Vec<f64>,
    /// smoothing length h_i, m
    pub h: Vec<f64>,
    /// index into `materials`
    pub material: Vec<usize>,
    /// MSPH group (particles of one material and size), any labels
    pub group: Vec<usize>,
    pub materials: Vec<MaterialSpec>,
    /// spin, rad/s
    pub omega: f64,
    /// gravity's radial component, m/s^2
    pub gravity: f64,
    /// radius where moving particles stop (pellet bottom / pipe wall), m
    pub r_stop: f64,
    /// time step, s
    pub dt: f64,
    /// number of steps
    pub steps: u64,
    /// record every this many steps (the last step is always recorded)
    pub output_every: u64,
    pub integrator: PositionIntegrator,
    pub temperature: TemperatureModel,
    pub kernel: KernelKind,
    /// rebuild a group's stencils when a member moved this fraction of h
    pub rebuild_fraction: f64,
}

/// Recorded history, one entry per (output time, particle), time-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Columns {
    pub time: Vec<f64>,
    pub particle: Vec<u32>,
    pub r: Vec<f64>,
    pub temperature: Vec<f64>,
    /// NaN for materials without a viscosity law (static solids)
    pub viscosity: Vec<f64>,
    pub velocity: Vec<f64>,
    pub velocity_exact: Vec<f64>,
    pub velocity_gradient: Vec<f64>,
    pub arrested: Vec<bool>,
    pub at_boundary: Vec<bool>,
}

/// The heat solver's part of a [`SimulationState`].
#[derive(Debug, Clone, PartialEq)]
pub struct HeatState {
    /// time marched, s
    pub time: f64,
    /// steps taken
    pub steps: u64,
    /// heat released so far, J
    pub released: f64,
    /// heat lost so far, J
    pub lost: f64,
    /// temperature of the thermal cloud, K (checked, not set, by
    /// [`Simulation::set_state`]: the solver is built with it as its initial state)
    pub temperature: Vec<f64>,
    /// conversion of the thermal cloud (checked like `temperature`)
    pub conversion: Vec<f64>,
}

/// Everything about a run in progress that changes as it runs: with the scene
/// it was built from, enough to continue it bit for bit
/// ([`Simulation::state`], [`Simulation::set_state`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationState {
    pub step: u64,
    /// the temperature history's last interval (changes rounding at knots)
    pub hint: u64,
    pub rebuilds: u64,
    pub temp_dirty: bool,
    /// per particle
    pub r: Vec<f64>,
    pub arrested: Vec<bool>,
    pub at_boundary: Vec<bool>,
    pub temperature: Vec<f64>,
    pub viscosity: Vec<f64>,
    pub mobility: Vec<f64>,
    pub velocity_exact: Vec<f64>,
    pub velocity: Vec<f64>,
    pub velocity_gradient: Vec<f64>,
    /// per material
    pub viscosity_material: Vec<f64>,
    /// per particle: the radius its group's stencils were last built at
    pub r_built: Vec<f64>,
    /// per particle: the radius the Shepard weights were last built at
    pub r_interp: Vec<f64>,
    /// the history so far
    pub columns: Columns,
    /// the heat solver's counters (solved temperature only)
    pub heat: Option<HeatState>,
}

struct Group {
    members: Vec<usize>,
    stencils: Stencils,
    r_built: Vec<f64>,
    h_min: f64,
}

/// A run in progress; advance it in chunks (so the caller can report
/// progress and stop between chunks).
pub struct Simulation {
    scene: SettlingScene,
    r: Vec<f64>,
    arrested: Vec<bool>,
    at_boundary: Vec<bool>,
    groups: Vec<Group>,
    step: u64,
    hint: usize,
    /// per particle: current temperature, mobility k, exact V, MSPH V and dV/dr
    temp: Vec<f64>,
    /// per particle: viscosity at its temperature (NaN: no law)
    eta: Vec<f64>,
    /// per particle: Shepard weights into the thermal cloud (solved temperature)
    interp: Vec<Vec<(u32, f64)>>,
    /// the radii `interp` was built at
    r_interp: Vec<f64>,
    mobility: Vec<f64>,
    exact: Vec<f64>,
    v_msph: Vec<f64>,
    dv_msph: Vec<f64>,
    /// per material: viscosity at a uniform temperature
    eta_material: Vec<f64>,
    /// the solved temperature changed since it was last interpolated
    temp_dirty: bool,
    /// group-local scratch
    local_in: Vec<f64>,
    local_out: Vec<f64>,
    pub columns: Columns,
    pub rebuilds: u64,
}

fn positive(field: &str, i: usize, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(CoreError::input(
            format!("{field}[{i}]"),
            format!("value is {v}; it must be positive and finite"),
        ))
    }
}

impl Simulation {
    /// Validate the scene, build the MSPH groups, record t = 0.
    pub fn new(scene: SettlingScene) -> Result<Self> {
        let n = scene.r.len();
        if n == 0 {
            return Err(CoreError::input("particles", "the particle set is empty"));
        }
        for (name, len) in [
            ("z", scene.z.len()),
            ("diameter", scene.diameter.len()),
            ("h", scene.h.len()),
            ("material", scene.material.len()),
            ("group", scene.group.len()),
        ] {
            if len != n {
                return Err(CoreError::input(
                    format!("particles.{name}"),
                    format!("{len} values for {n} particles"),
                ));
            }
        }
        for i in 0..n {
            if !(scene.r[i].is_finite() && scene.r[i] >= 0.0) {
                return Err(CoreError::input(
                    format!("particles.r[{i}]"),
                    format!("value is {}; radii must be finite and >= 0", scene.r[i]),
                ));
            }
            if !scene.z[i].is_finite() {
                return Err(CoreError::input(
                    format!("particles.z[{i}]"),
                    format!("value is {}", scene.z[i]),
                ));
            }
            positive("particles.diameter", i, scene.diameter[i])?;
            positive("particles.h", i, scene.h[i])?;
            if scene.material[i] >= scene.materials.len() {
                return Err(CoreError::input(
                    format!("particles.material[{i}]"),
                    format!(
                        "index {} but only {} materials",
                        scene.material[i],
                        scene.materials.len()
                    ),
                ));
            }
        }
        for (m, mat) in scene.materials.iter().enumerate() {
            positive("materials.rho_particle", m, mat.rho_particle)?;
            positive("materials.rho_melt", m, mat.rho_melt)?;
            positive("materials.solidus", m, mat.solidus)?;
            if let Some(law) = &mat.viscosity {
                law.validate(&format!("materials[{m}].viscosity"))?;
            }
        }
        for (name, v) in [
            ("omega", scene.omega),
            ("dt", scene.dt),
            ("r_stop", scene.r_stop),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(CoreError::input(
                    name,
                    format!("value is {v}; it must be positive and finite"),
                ));
            }
        }
        if !scene.gravity.is_finite() {
            return Err(CoreError::input(
                "gravity",
                format!("value is {}", scene.gravity),
            ));
        }
        if scene.steps == 0 || scene.output_every == 0 {
            return Err(CoreError::input(
                "t_end",
                "the run needs at least one step and one output",
            ));
        }
        if !(scene.rebuild_fraction > 0.0 && scene.rebuild_fraction.is_finite()) {
            return Err(CoreError::input("rebuild_fraction", "must be positive"));
        }
        // groups of moving particles
        let mut labels: Vec<usize> = (0..n)
            .filter(|&i| scene.materials[scene.material[i]].viscosity.is_some())
            .map(|i| scene.group[i])
            .collect();
        labels.sort_unstable();
        labels.dedup();
        let mut groups = Vec::with_capacity(labels.len());
        for label in labels {
            let members: Vec<usize> = (0..n)
                .filter(|&i| {
                    scene.group[i] == label
                        && scene.materials[scene.material[i]].viscosity.is_some()
                })
                .collect();
            groups.push(Self::build_group(&scene, &scene.r, members)?);
        }
        let mut sim = Self {
            r: scene.r.clone(),
            arrested: vec![false; n],
            at_boundary: scene.r.iter().map(|&r| r >= scene.r_stop).collect(),
            groups,
            step: 0,
            hint: 0,
            temp: vec![f64::NAN; n],
            interp: Vec::new(),
            r_interp: scene.r.clone(),
            mobility: vec![0.0; n],
            exact: vec![0.0; n],
            v_msph: vec![0.0; n],
            dv_msph: vec![0.0; n],
            eta: vec![f64::NAN; n],
            eta_material: vec![f64::NAN; scene.materials.len()],
            temp_dirty: true,
            local_in: Vec::new(),
            local_out: Vec::new(),
            columns: Columns::default(),
            rebuilds: 0,
            scene,
        };
        sim.update_interpolation()?;
        sim.evaluate(true)?;
        sim.record();
        Ok(sim)
    }

    fn build_group(scene: &SettlingScene, r: &[f64], members: Vec<usize>) -> Result<Group> {
        let mut pts = Vec::with_capacity(2 * members.len());
        let mut h = Vec::with_capacity(members.len());
        for &i in &members {
            pts.push(r[i]);
            pts.push(scene.z[i]);
            h.push(scene.h[i]);
        }
        let options = StencilOptions {
            kernel: scene.kernel,
            order: 1,
            policy: IllConditionedPolicy::Fallback,
            laplacian: false,
            derivatives: true,
            ..Default::default()
        };
        let stencils = Stencils::build(&pts, 2, &h, None, options)?;
        Ok(Group {
            r_built: members.iter().map(|&i| r[i]).collect(),
            h_min: h.iter().cloned().fold(f64::INFINITY, f64::min),
            members,
            stencils,
        })
    }

    /// The scene this run was built from.
    pub fn scene(&self) -> &SettlingScene {
        &self.scene
    }

    /// Steps taken so far.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// True once every step has been taken.
    pub fn finished(&self) -> bool {
        self.step >= self.scene.steps
    }

    /// The MSPH groups' stencils (for diagnostics).
    pub fn group_stencils(&self) -> impl Iterator<Item = (&[usize], &Stencils)> {
        self.groups.iter().map(|g| (&g.members[..], &g.stencils))
    }

    fn time(&self) -> f64 {
        self.step as f64 * self.scene.dt
    }

    /// Temperature, viscosities, arrest, the field V and its MSPH
    /// reconstruction at the current state.
    ///
    /// Only what is needed: when `recording` is false, groups whose members
    /// have all stopped are skipped, and viscosities are evaluated only if
    /// something still moves.
    fn evaluate(&mut self, recording: bool) -> Result<()> {
        let any_moving = self.groups.iter().any(|g| {
            g.members
                .iter()
                .any(|&i| !(self.arrested[i] || self.at_boundary[i]))
        });
        if !recording && !any_moving {
            return Ok(());
        }
        let sc = &self.scene;
        let t_now = self.step as f64 * sc.dt;
        match &sc.temperature {
            TemperatureModel::Prescribed(history) => {
                // uniform: one viscosity per material
                let t = history.at(t_now, &mut self.hint);
                self.temp.fill(t);
                for (m, mat) in sc.materials.iter().enumerate() {
                    self.eta_material[m] = mat.viscosity.map_or(f64::NAN, |law| law.eval(t));
                }
                for i in 0..self.r.len() {
                    self.eta[i] = self.eta_material[sc.material[i]];
                }
            }
            TemperatureModel::Solved { solver, .. } => {
                // temperatures change only when the heat solver steps or the
                // interpolation weights are rebuilt
                if self.temp_dirty {
                    let field = solver.temperature();
                    for (i, w) in self.interp.iter().enumerate() {
                        self.temp[i] = w.iter().map(|&(j, wj)| wj * field[j as usize]).sum();
                        let law = sc.materials[sc.material[i]].viscosity;
                        self.eta[i] = law.map_or(f64::NAN, |law| law.eval(self.temp[i]));
                    }
                    self.temp_dirty = false;
                }
            }
        }
        for g in &self.groups {
            if !recording
                && g.members
                    .iter()
                    .all(|&i| self.arrested[i] || self.at_boundary[i])
            {
                continue;
            }
            self.local_in.clear();
            for &i in &g.members {
                let mat = &sc.materials[sc.material[i]];
                if self.temp[i] < mat.solidus {
                    self.arrested[i] = true;
                }
                let k = settling::mobility(
                    sc.diameter[i],
                    mat.rho_particle - mat.rho_melt,
                    self.eta[i],
                );
                self.mobility[i] = k;
                self.exact[i] = settling::velocity(k, sc.omega, self.r[i], sc.gravity);
                self.local_in.push(self.exact[i]);
            }
            // the field V(R) of the group, reconstructed: f, f_r, f_z per member
            self.local_out.resize(3 * g.members.len(), 0.0);
            g.stencils
                .derivatives_into(&self.local_in, &mut self.local_out);
            for (k, &i) in g.members.iter().enumerate() {
                let (v, dv) = (self.local_out[3 * k], self.local_out[3 * k + 1]);
                let moving = !(self.arrested[i] || self.at_boundary[i]);
                if moving && !(v.is_finite() && dv.is_finite()) {
                    return Err(CoreError::Numerical {
                        step: self.step,
                        time: t_now,
                        particle: i,
                        field: "velocity".into(),
                        value: if v.is_finite() { dv } else { v },
                    });
                }
                self.v_msph[i] = v;
                self.dv_msph[i] = dv;
            }
        }
        Ok(())
    }

    fn moving(&self, i: usize) -> bool {
        self.scene.materials[self.scene.material[i]]
            .viscosity
            .is_some()
            && !(self.arrested[i] || self.at_boundary[i])
    }

    /// Append the current state to the columns.
    fn record(&mut self) {
        let t = self.time();
        let c = &mut self.columns;
        for i in 0..self.r.len() {
            let m = self.scene.material[i];
            let moving = self.scene.materials[m].viscosity.is_some()
                && !(self.arrested[i] || self.at_boundary[i]);
            let pick = |x: f64| if moving { x } else { 0.0 };
            c.time.push(t);
            c.particle.push(i as u32);
            c.r.push(self.r[i]);
            c.temperature.push(self.temp[i]);
            c.viscosity.push(self.eta[i]);
            c.velocity.push(pick(self.v_msph[i]));
            c.velocity_exact.push(pick(self.exact[i]));
            c.velocity_gradient.push(pick(self.dv_msph[i]));
            c.arrested.push(self.arrested[i]);
            c.at_boundary.push(self.at_boundary[i]);
        }
    }

    /// Take up to `max_steps` steps; returns true when the run is complete.
    pub fn advance(&mut self, max_steps: u64) -> Result<bool> {
        let end = (self.step + max_steps).min(self.scene.steps);
        while self.step < end {
            let (dt, omega, g, r_stop) = (
                self.scene.dt,
                self.scene.omega,
                self.scene.gravity,
                self.scene.r_stop,
            );
            let integrator = self.scene.integrator;
            // the exponential update takes the viscosity at mid-step when the
            // history is prescribed: exact for piecewise-constant viscosity,
            // second order for a smooth history
            let mid = match (&self.scene.temperature, integrator) {
                (TemperatureModel::Prescribed(history), PositionIntegrator::Exponential) => {
                    let t_mid = (self.step as f64 + 0.5) * dt;
                    let mut hint = self.hint;
                    Some(history.at(t_mid, &mut hint))
                }
                _ => None,
            };
            for gi in 0..self.groups.len() {
                for k in 0..self.groups[gi].members.len() {
                    let i = self.groups[gi].members[k];
                    if !self.moving(i) {
                        continue;
                    }
                    let sc = &self.scene;
                    let k_step = match mid {
                        Some(t_mid) => {
                            let mat = &sc.materials[sc.material[i]];
                            let eta = mat.viscosity.map_or(f64::NAN, |law| law.eval(t_mid));
                            settling::mobility(sc.diameter[i], mat.rho_particle - mat.rho_melt, eta)
                        }
                        None => self.mobility[i],
                    };
                    let r =
                        settling::step(integrator, self.r[i], self.v_msph[i], k_step, omega, g, dt);
                    if r >= r_stop {
                        self.r[i] = r_stop;
                        self.at_boundary[i] = true;
                    } else {
                        self.r[i] = r;
                    }
                }
            }
            self.step += 1;
            if let TemperatureModel::Solved {
                solver, heat_every, ..
            } = &mut self.scene.temperature
            {
                if self.step.is_multiple_of(*heat_every) {
                    solver.step(*heat_every as f64 * dt)?;
                    self.temp_dirty = true;
                }
            }
            self.maybe_rebuild()?;
            let recording =
                self.step.is_multiple_of(self.scene.output_every) || self.step == self.scene.steps;
            self.evaluate(recording)?;
            if recording {
                self.record();
            }
        }
        Ok(self.finished())
    }

    /// Rebuild a group's stencils once any member has moved `rebuild_fraction` of h.
    fn maybe_rebuild(&mut self) -> Result<()> {
        for gi in 0..self.groups.len() {
            let g = &self.groups[gi];
            let limit = self.scene.rebuild_fraction * g.h_min;
            let moved = g
                .members
                .iter()
                .zip(&g.r_built)
                .any(|(&i, &r0)| (self.r[i] - r0).abs() > limit);
            if moved {
                let members = g.members.clone();
                self.groups[gi] = Self::build_group(&self.scene, &self.r, members)?;
                self.rebuilds += 1;
                self.update_interpolation()?;
            }
        }
        Ok(())
    }

    /// Shepard weights of each moving particle into the thermal cloud.
    fn update_interpolation(&mut self) -> Result<()> {
        let TemperatureModel::Solved { solver, points, .. } = &self.scene.temperature else {
            return Ok(());
        };
        let kernel = Kernel::new(self.scene.kernel, 2)?;
        let vol = &solver.operators().volumes;
        if points.len() != solver.len() {
            return Err(CoreError::input(
                "temperature.points",
                format!(
                    "{} points for a thermal cloud of {} particles",
                    points.len(),
                    solver.len()
                ),
            ));
        }
        // thermal particle j in the solver's numbering (its temperatures and volumes)
        let point = |j: usize| points[solver.order().map_or(j, |o| o[j])];
        let n = self.r.len();
        self.interp.resize(n, Vec::new());
        self.temp_dirty = true;
        self.r_interp.clone_from(&self.r);
        for i in 0..n {
            self.interp[i].clear();
            let h = self.scene.h[i];
            let (ri, zi) = (self.r[i], self.scene.z[i]);
            let mut total = 0.0;
            for j in 0..solver.len() {
                let p = point(j);
                let q2 = ((p[0] - ri).powi(2) + (p[1] - zi).powi(2)) / (h * h);
                let w = kernel.radial_q2(q2).0 * vol[j];
                if w > 0.0 {
                    self.interp[i].push((j as u32, w));
                    total += w;
                }
            }
            if total <= 0.0 {
                return Err(CoreError::input(
                    format!("particles[{i}]"),
                    format!(
                        "no thermal particle within 2h = {:e} m of (r, z) = ({ri:e}, {zi:e}) m: \
                         the thermal domain must cover every particle",
                        2.0 * h
                    ),
                ));
            }
            for w in self.interp[i].iter_mut() {
                w.1 /= total;
            }
        }
        Ok(())
    }

    /// The run's state: with the scene, enough to continue bit for bit.
    pub fn state(&self) -> SimulationState {
        let mut r_built = self.r.clone();
        for g in &self.groups {
            for (&i, &r0) in g.members.iter().zip(&g.r_built) {
                r_built[i] = r0;
            }
        }
        SimulationState {
            step: self.step,
            hint: self.hint as u64,
            rebuilds: self.rebuilds,
            temp_dirty: self.temp_dirty,
            r: self.r.clone(),
            arrested: self.arrested.clone(),
            at_boundary: self.at_boundary.clone(),
            temperature: self.temp.clone(),
            viscosity: self.eta.clone(),
            mobility: self.mobility.clone(),
            velocity_exact: self.exact.clone(),
            velocity: self.v_msph.clone(),
            velocity_gradient: self.dv_msph.clone(),
            viscosity_material: self.eta_material.clone(),
            r_built,
            r_interp: self.r_interp.clone(),
            columns: self.columns.clone(),
            heat: self.heat().map(|h| HeatState {
                time: h.time,
                steps: h.steps,
                released: h.released,
                lost: h.lost,
                // the input's order: a resumed run builds its solver from these
                temperature: h.in_input_order(h.temperature()),
                conversion: h.in_input_order(h.conversion()),
            }),
        }
    }

    /// Outputs recorded after `step` steps (t = 0, every `output_every`, the last).
    fn outputs_at(&self, step: u64) -> u64 {
        let every = self.scene.output_every;
        let last = u64::from(step == self.scene.steps && !step.is_multiple_of(every));
        1 + step / every + last
    }

    /// Continue from `state` (taken by [`Simulation::state`] from a run of the
    /// same scene). Everything is checked before anything changes: on an error
    /// the run is as it was. With a solved temperature the heat solver must
    /// already hold the state's temperature and conversion (build it with them
    /// as its initial fields); its counters are set from the state.
    pub fn set_state(&mut self, state: SimulationState) -> Result<()> {
        let n = self.r.len();
        let nm = self.scene.materials.len();
        let bad =
            |field: &str, message: String| CoreError::input(format!("state.{field}"), message);
        if state.step > self.scene.steps {
            return Err(bad(
                "step",
                format!("{} but the run has {} steps", state.step, self.scene.steps),
            ));
        }
        for (name, len, want) in [
            ("r", state.r.len(), n),
            ("arrested", state.arrested.len(), n),
            ("at_boundary", state.at_boundary.len(), n),
            ("temperature", state.temperature.len(), n),
            ("viscosity", state.viscosity.len(), n),
            ("mobility", state.mobility.len(), n),
            ("velocity_exact", state.velocity_exact.len(), n),
            ("velocity", state.velocity.len(), n),
            ("velocity_gradient", state.velocity_gradient.len(), n),
            ("viscosity_material", state.viscosity_material.len(), nm),
            ("r_built", state.r_built.len(), n),
            ("r_interp", state.r_interp.len(), n),
        ] {
            if len != want {
                return Err(bad(name, format!("{len} values, expected {want}")));
            }
        }
        for (name, v) in [
            ("r", &state.r),
            ("r_built", &state.r_built),
            ("r_interp", &state.r_interp),
        ] {
            if let Some((i, x)) = v
                .iter()
                .enumerate()
                .find(|(_, x)| !(x.is_finite() && **x >= 0.0))
            {
                return Err(bad(
                    &format!("{name}[{i}]"),
                    format!("value is {x}; radii must be finite and >= 0"),
                ));
            }
        }
        let c = &state.columns;
        let rows = c.time.len();
        for (name, len) in [
            ("particle", c.particle.len()),
            ("r", c.r.len()),
            ("temperature", c.temperature.len()),
            ("viscosity", c.viscosity.len()),
            ("velocity", c.velocity.len()),
            ("velocity_exact", c.velocity_exact.len()),
            ("velocity_gradient", c.velocity_gradient.len()),
            ("arrested", c.arrested.len()),
            ("at_boundary", c.at_boundary.len()),
        ] {
            if len != rows {
                return Err(bad(
                    &format!("columns.{name}"),
                    format!("{len} rows, but columns.time has {rows}"),
                ));
            }
        }
        let want_rows = self.outputs_at(state.step) as usize * n;
        if rows != want_rows {
            return Err(bad(
                "columns",
                format!(
                    "{rows} rows, but {} outputs of {n} particles are recorded by step {}",
                    want_rows / n,
                    state.step
                ),
            ));
        }
        if let Some((k, &p)) = c
            .particle
            .iter()
            .enumerate()
            .find(|(_, &p)| p as usize >= n)
        {
            return Err(bad(
                &format!("columns.particle[{k}]"),
                format!("particle {p} of {n}"),
            ));
        }
        match (self.heat(), &state.heat) {
            (None, None) => {}
            (Some(_), None) => {
                return Err(bad(
                    "heat",
                    "missing: the run solves the temperature".into(),
                ));
            }
            (None, Some(_)) => {
                return Err(bad(
                    "heat",
                    "given, but the run's temperature is prescribed".into(),
                ));
            }
            (Some(h), Some(hs)) => {
                let same = |a: &[f64], b: &[f64]| {
                    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
                };
                // the state's fields are in the input's order (see `state`)
                for (name, held, saved) in [
                    (
                        "temperature",
                        h.in_input_order(h.temperature()),
                        &hs.temperature,
                    ),
                    (
                        "conversion",
                        h.in_input_order(h.conversion()),
                        &hs.conversion,
                    ),
                ] {
                    if !same(&held, saved) {
                        return Err(bad(
                            &format!("heat.{name}"),
                            "the heat solver does not hold the state's field: build it with the \
                             state's temperature and conversion as its initial fields"
                                .into(),
                        ));
                    }
                }
                if !(hs.time.is_finite() && hs.time >= 0.0) {
                    return Err(bad("heat.time", format!("value is {}", hs.time)));
                }
            }
        }
        // the stencils as they were last built, then the interpolation weights
        let mut groups = Vec::with_capacity(self.groups.len());
        for g in &self.groups {
            groups.push(Self::build_group(
                &self.scene,
                &state.r_built,
                g.members.clone(),
            )?);
        }
        let (old_r_interp, old_dirty) = (self.r_interp.clone(), self.temp_dirty);
        let r_now = std::mem::replace(&mut self.r, state.r_interp);
        if let Err(e) = self.update_interpolation() {
            // put the old weights back (they were built from these radii before)
            self.r = old_r_interp;
            let _ = self.update_interpolation();
            self.r = r_now;
            self.temp_dirty = old_dirty;
            return Err(e);
        }
        self.groups = groups;
        self.step = state.step;
        self.hint = state.hint as usize;
        self.rebuilds = state.rebuilds;
        self.temp_dirty = state.temp_dirty;
        self.r = state.r;
        self.arrested = state.arrested;
        self.at_boundary = state.at_boundary;
        self.temp = state.temperature;
        self.eta = state.viscosity;
        self.mobility = state.mobility;
        self.exact = state.velocity_exact;
        self.v_msph = state.velocity;
        self.dv_msph = state.velocity_gradient;
        self.eta_material = state.viscosity_material;
        self.columns = state.columns;
        if let (TemperatureModel::Solved { solver, .. }, Some(hs)) =
            (&mut self.scene.temperature, state.heat)
        {
            solver.time = hs.time;
            solver.steps = hs.steps;
            solver.released = hs.released;
            solver.lost = hs.lost;
        }
        Ok(())
    }

    /// The heat solver, when the temperature is solved.
    pub fn heat(&self) -> Option<&HeatSolver> {
        match &self.scene.temperature {
            TemperatureModel::Solved { solver, .. } => Some(solver),
            TemperatureModel::Prescribed(_) => None,
        }
    }
}
