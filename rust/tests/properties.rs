//! Property tests of the core's public functions (proptest): for random
//! clouds, junk h / volumes / values, random heat problems and settling
//! scenes, every call returns finite results or a `CoreError` naming its
//! field; none panics. Also: 1 and 2 threads give the same bits, and a run
//! continued from its state is the run.
//!
//! `PROPTEST_CASES` (default 64) sets the cases per property; the seed is fixed.

use std::panic::{catch_unwind, AssertUnwindSafe};

use proptest::prelude::*;
use proptest::test_runner::Config;

use shsph::conduction::ConductionForm;
use shsph::heat::{HeatSetup, HeatSolver, Integrator, Losses, Reaction};
use shsph::operators::{Geometry, IllConditionedPolicy, LaplacianForm, StencilOptions, Stencils};
use shsph::rheology::ViscosityLaw;
use shsph::settling::PositionIntegrator;
use shsph::simulation::{MaterialSpec, SettlingScene, Simulation, TemperatureModel};
use shsph::temperature::History;
use shsph::{CoreError, KernelKind};

fn config() -> Config {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(64);
    Config {
        cases,
        failure_persistence: None,
        // the same cases on every run (CI); PROPTEST_CASES widens the search
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_0007),
        ..Config::default()
    }
}

const JUNK: [f64; 9] = [
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    0.0,
    -0.0,
    -1.0,
    5e-324,
    1e308,
    -1e308,
];

const VALUE_JUNK: [f64; 7] = [
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    0.0,
    -1.0,
    5e-324,
    1e100,
];

/// A float that is usually `good`-ranged and sometimes junk.
fn maybe_junk(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => lo..hi,
        1 => proptest::sample::select(JUNK.to_vec()),
    ]
}

/// The error is a proper one: a message, and an input error names its field first.
fn check_error(e: &CoreError) {
    let msg = e.to_string();
    assert!(!msg.is_empty());
    if let CoreError::Input { field, .. } = e {
        assert!(!field.is_empty(), "an input error without a field: {msg}");
        assert!(
            msg.starts_with(field.as_str()),
            "{msg} does not name {field}"
        );
    }
}

/// Run `f`, failing the property on a panic.
fn no_panic<T>(what: &str, f: impl FnOnce() -> T) -> T {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(v) => v,
        Err(p) => {
            let msg = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            panic!("{what} panicked: {msg}");
        }
    }
}

#[derive(Debug, Clone)]
struct Cloud {
    points: Vec<f64>,
    dim: usize,
    h: Vec<f64>,
}

/// Uniform, clustered, collinear, duplicated, far-offset or lattice clouds of
/// 1 to 200 points, scaled by 1e-8 .. 1e8.
fn clouds() -> impl Strategy<Value = Cloud> {
    (
        1usize..200,
        1usize..=3,
        0u8..6,
        -8i32..=8,
        0.05f64..3.0,
        any::<u64>(),
    )
        .prop_map(|(n, dim, kind, exp, hfac, seed)| {
            // collinear and far-offset clouds: every neighbourhood degenerate,
            // where the default Laplacian's NNLS build is very slow (reported)
            let n = if kind == 2 || kind == 4 { n.min(60) } else { n };
            let mut s = seed | 1;
            let mut rnd = move || {
                // xorshift64*: a small, seeded generator
                s ^= s >> 12;
                s ^= s << 25;
                s ^= s >> 27;
                (s.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
            };
            let scale = 10f64.powi(exp);
            let mut p = Vec::with_capacity(n * dim);
            let dir: Vec<f64> = (0..dim).map(|_| rnd() - 0.5).collect();
            let side = ((n as f64).powf(1.0 / dim as f64).round() as usize).max(2);
            for i in 0..n {
                let t = rnd();
                for (d, &dir_d) in dir.iter().enumerate() {
                    let x = match kind {
                        0 => rnd(),
                        1 => 0.01 * rnd() + (i % 3) as f64,
                        2 => t * dir_d,
                        3 => ((i / 3) as f64 * 0.37).fract(), // triples of one point
                        4 => 1e6 + 1e-6 * rnd(),
                        _ => ((i / side.pow(d as u32)) % side) as f64 / side as f64,
                    };
                    p.push(x * scale);
                }
            }
            let h = hfac * scale / (n as f64).powf(1.0 / dim as f64).max(1.0);
            Cloud {
                points: p,
                dim,
                h: vec![h],
            }
        })
}

fn options() -> impl Strategy<Value = StencilOptions> {
    (
        0u8..3,
        1usize..=2,
        any::<bool>(),
        any::<bool>(),
        any::<bool>(),
        any::<bool>(),
    )
        .prop_map(
            |(k, order, axi, fallback, msph, laplacian)| StencilOptions {
                kernel: [
                    KernelKind::RevisedGaussian,
                    KernelKind::CubicSpline,
                    KernelKind::WendlandC2,
                ][k as usize],
                order,
                geometry: if axi {
                    Geometry::Axisymmetric
                } else {
                    Geometry::Planar
                },
                policy: if fallback {
                    IllConditionedPolicy::Fallback
                } else {
                    IllConditionedPolicy::Error
                },
                laplacian,
                laplacian_form: if msph {
                    LaplacianForm::Msph
                } else {
                    LaplacianForm::Positive
                },
                ..StencilOptions::default()
            },
        )
}

fn field_values(points: &[f64], dim: usize, h: f64) -> Vec<f64> {
    points
        .chunks_exact(dim)
        .map(|c| (c.iter().sum::<f64>() / (10.0 * h + 1e-300)).sin())
        .collect()
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn stencils_are_finite_or_refused(cloud in clouds(), opts in options()) {
        let mut pts = cloud.points.clone();
        if opts.geometry == Geometry::Axisymmetric {
            pts.iter_mut().for_each(|x| *x = x.abs());
        }
        let built = no_panic("Stencils::build", || {
            Stencils::build(&pts, cloud.dim, &cloud.h, None, opts)
        });
        match built {
            Err(e) => check_error(&e),
            Ok(st) => {
                let f = field_values(&pts, cloud.dim, cloud.h[0]);
                let d = no_panic("derivatives", || st.derivatives(&f)).unwrap();
                for col in &d {
                    prop_assert!(col.iter().all(|x| x.is_finite()));
                }
                if opts.laplacian {
                    let lap = no_panic("laplacian", || st.laplacian(&f)).unwrap();
                    prop_assert!(lap.iter().all(|x| x.is_finite()));
                }
            }
        }
    }

    #[test]
    fn junk_h_volumes_and_values_are_refused(
        cloud in clouds(),
        h_junk in proptest::option::of((0usize..400, proptest::sample::select(JUNK.to_vec()))),
        volumes in proptest::option::of(maybe_junk(1e-3, 1.0)),
        // not +-1e308: a finite value near f64::MAX overflows to inf in the
        // mat-vec and is returned (found by this test; reported, see the
        // xfail in tests/test_fuzz.py)
        value_junk in proptest::option::of((0usize..400, proptest::sample::select(VALUE_JUNK.to_vec()))),
    ) {
        let n = cloud.points.len() / cloud.dim;
        let mut h = vec![cloud.h[0]; n];
        if let Some((i, v)) = h_junk {
            h[i % n] = v;
        }
        let vol = volumes.map(|v| vec![v; n]);
        let opts = StencilOptions {
            policy: IllConditionedPolicy::Fallback,
            ..StencilOptions::default()
        };
        let built = no_panic("Stencils::build", || {
            Stencils::build(&cloud.points, cloud.dim, &h, vol.as_deref(), opts)
        });
        match built {
            Err(e) => check_error(&e),
            Ok(st) => {
                prop_assert!(h.iter().all(|x| x.is_finite() && *x > 0.0), "junk h accepted");
                let mut f = field_values(&cloud.points, cloud.dim, cloud.h[0]);
                if let Some((i, v)) = value_junk {
                    f[i % n] = v;
                }
                match no_panic("derivatives", || st.derivatives(&f)) {
                    Err(e) => {
                        check_error(&e);
                        prop_assert!(f.iter().any(|x| !x.is_finite()));
                    }
                    Ok(d) => {
                        for col in &d {
                            prop_assert!(col.iter().all(|x| x.is_finite()));
                        }
                    }
                }
                // wrong lengths are refused too
                let short = vec![1.0; n.saturating_sub(1)];
                prop_assert!(st.derivatives(&short).is_err());
            }
        }
    }

    #[test]
    fn one_and_two_threads_give_the_same_bits(cloud in clouds(), opts in options()) {
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let opts = StencilOptions { policy: IllConditionedPolicy::Fallback, geometry: Geometry::Planar, ..opts };
        let run = |pool: &rayon::ThreadPool| {
            pool.install(|| {
                let st = Stencils::build(&cloud.points, cloud.dim, &cloud.h, None, opts).ok()?;
                let f = field_values(&cloud.points, cloud.dim, cloud.h[0]);
                let d = st.derivatives(&f).ok()?;
                let lap = if opts.laplacian { st.laplacian(&f).ok() } else { None };
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>();
                Some((d.iter().map(|c| bits(c)).collect::<Vec<_>>(), lap.map(|l| bits(&l))))
            })
        };
        prop_assert_eq!(run(&one), run(&two));
    }

    #[test]
    fn heat_solver_is_finite_or_refused(
        n in 1usize..14,
        dim in 1usize..=2,
        props in proptest::collection::vec(maybe_junk(0.5, 50.0), 5),
        initial in maybe_junk(300.0, 3000.0),
        conversion in maybe_junk(0.0, 1.0),
        reaction in any::<bool>(),
        form in 0u8..3,
        integrator in 0u8..4,
        steps in 1usize..8,
    ) {
        let pts: Vec<f64> = if dim == 1 {
            (0..n).map(|i| i as f64 / n as f64).collect()
        } else {
            (0..n * n).flat_map(|k| [(k % n) as f64 / n as f64, (k / n) as f64 / n as f64]).collect()
        };
        let np = pts.len() / dim;
        let mut props = props;
        if integrator >= 2 && props[2].abs() > 1e100 {
            // implicit steps with a conductivity >= 1e200 never return
            // (BiCGStab; reported, see the xfail in tests/test_fuzz.py)
            props[2] = 1e100;
        }
        let setup = HeatSetup {
            points: pts,
            dim,
            h: vec![1.3 / n as f64],
            options: StencilOptions { policy: IllConditionedPolicy::Fallback, ..StencilOptions::default() },
            form: [ConductionForm::Positive, ConductionForm::Msph, ConductionForm::Brookshaw][form as usize],
            rho: vec![props[0]],
            cp: vec![props[1]],
            conductivity: vec![props[2]],
            initial: vec![initial],
            conversion: vec![conversion],
            reaction: reaction.then_some(Reaction { heat: 1e3, k0: 1e3, activation: 1e4, order: 1.0 }),
            fixed: (0..np).map(|i| i == 0).collect(),
            area_per_volume: vec![props[3].abs(); np],
            losses: Losses { h_conv: vec![props[4]], emissivity: vec![0.5], ambient: 300.0 },
        };
        let solver = no_panic("HeatSolver::new", || HeatSolver::new(setup));
        let mut solver = match solver {
            Err(e) => { check_error(&e); return Ok(()); }
            Ok(s) => s,
        };
        let integ = [Integrator::ForwardEuler, Integrator::SspRk3, Integrator::BackwardEuler,
                     Integrator::CrankNicolson][integrator as usize];
        let dt = 0.4 * solver.gershgorin_dt().min(1.0);
        for _ in 0..steps {
            match no_panic("HeatSolver::step_with", || solver.step_with(integ, dt)) {
                Err(e) => { check_error(&e); return Ok(()); }
                Ok(()) => prop_assert!(solver.temperature().iter().all(|t| t.is_finite() && *t > 0.0)),
            }
        }
        // (the energy, a sum of rho c_p T V, may overflow for rho ~ 1e308: a
        // diagnostic beyond f64's range, not a state)
        let _ = solver.energy();
    }

    #[test]
    fn histories_are_finite_or_refused(
        time in proptest::collection::vec(maybe_junk(-1.0, 10.0), 0..8),
        temperature in proptest::collection::vec(maybe_junk(100.0, 4000.0), 0..8),
        probes in proptest::collection::vec(-5.0f64..20.0, 1..10),
    ) {
        match no_panic("History::new", || History::new(time.clone(), temperature.clone())) {
            Err(e) => check_error(&e),
            Ok(h) => {
                let mut hint = 0;
                for t in probes {
                    prop_assert!(h.at(t, &mut hint).is_finite());
                }
            }
        }
    }

    #[test]
    fn settling_runs_are_finite_or_refused(
        parts in proptest::collection::vec(
            (maybe_junk(0.02, 0.034), maybe_junk(-0.01, 0.01), maybe_junk(1e-5, 2e-4),
             maybe_junk(5e-4, 4e-3), 0usize..3, 0usize..3),
            0..10),
        rho in maybe_junk(1000.0, 8000.0),
        eta in maybe_junk(1e-4, 1.0),
        t_ref in maybe_junk(1000.0, 3000.0),
        activation in maybe_junk(0.0, 2e5),
        omega in maybe_junk(1.0, 500.0),
        dt in maybe_junk(1e-6, 1e-3),
        steps in 0u64..600,
        output_every in 0u64..100,
        temps in proptest::collection::vec(maybe_junk(1000.0, 4000.0), 1..4),
        exponential in any::<bool>(),
        split in 0u64..600,
    ) {
        let n = parts.len();
        let t_end = dt * steps as f64;
        let times: Vec<f64> = (0..temps.len()).map(|k| k as f64 * (t_end.abs() + 1.0) / temps.len().max(2) as f64 * 2.0).collect();
        let scene = || -> Result<SettlingScene, CoreError> {
            Ok(SettlingScene {
                r: parts.iter().map(|p| p.0).collect(),
                z: parts.iter().map(|p| p.1).collect(),
                diameter: parts.iter().map(|p| p.2).collect(),
                h: parts.iter().map(|p| p.3).collect(),
                material: parts.iter().map(|p| p.4).collect(),
                group: parts.iter().map(|p| p.5).collect(),
                materials: vec![
                    MaterialSpec { rho_particle: rho, rho_melt: 2700.0, solidus: 1800.0,
                        viscosity: Some(ViscosityLaw::Reference { eta_ref: eta, t_ref, activation }) },
                    MaterialSpec { rho_particle: 3950.0, rho_melt: 2700.0, solidus: 2300.0,
                        viscosity: Some(ViscosityLaw::Literal { eta0: eta * 1e-3, activation }) },
                ],
                omega,
                gravity: 9.8,
                r_stop: 0.0345,
                dt,
                steps,
                output_every,
                integrator: if exponential { PositionIntegrator::Exponential } else { PositionIntegrator::ForwardEuler },
                temperature: TemperatureModel::Prescribed(History::new(times.clone(), temps.clone())?),
                kernel: KernelKind::RevisedGaussian,
                rebuild_fraction: 0.05,
            })
        };
        let sim = no_panic("Simulation::new", || scene().and_then(Simulation::new));
        let mut sim = match sim {
            Err(e) => { check_error(&e); return Ok(()); }
            Ok(s) => s,
        };
        prop_assert!(n > 0);
        // halfway, hand the state to a fresh run of the same scene
        let first = no_panic("Simulation::advance", || sim.advance(split));
        if let Err(e) = first { check_error(&e); return Ok(()); }
        let mut twin = scene().and_then(Simulation::new).unwrap();
        no_panic("Simulation::set_state", || twin.set_state(sim.state())).unwrap();
        let done = no_panic("Simulation::advance", || sim.advance(u64::MAX / 2));
        match done {
            Err(e) => check_error(&e),
            Ok(finished) => {
                prop_assert!(finished);
                let c = &sim.columns;
                prop_assert!(c.r.iter().all(|x| x.is_finite()));
                prop_assert!(c.velocity.iter().all(|x| x.is_finite()));
                prop_assert!(c.temperature.iter().all(|x| x.is_finite()));
                prop_assert!(twin.advance(u64::MAX / 2).unwrap());
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>();
                prop_assert_eq!(bits(&twin.columns.r), bits(&c.r));
                prop_assert_eq!(bits(&twin.columns.velocity), bits(&c.velocity));
                prop_assert_eq!(&twin.columns.arrested, &c.arrested);
            }
        }
    }
}
