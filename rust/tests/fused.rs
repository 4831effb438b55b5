//! The fused explicit steps: two to four forward-Euler steps in one pass give
//! the same bits as single steps, and any thread count gives the same bits.

use shsph::conduction::ConductionForm;
use shsph::heat::{HeatSetup, HeatSolver, Integrator, Losses, Reaction};
use shsph::operators::StencilOptions;

/// A side x side lattice on the unit square with a hot spot, fixed edges.
fn setup(side: usize, form: ConductionForm, reaction: bool, losses: bool) -> HeatSetup {
    let dx = 1.0 / (side - 1) as f64;
    let mut points = Vec::with_capacity(2 * side * side);
    let (mut initial, mut fixed, mut area) = (vec![], vec![], vec![]);
    for j in 0..side {
        for i in 0..side {
            let (x, y) = (i as f64 * dx, j as f64 * dx);
            points.extend([x, y]);
            initial.push(300.0 + 500.0 * (-((x - 0.4).powi(2) + (y - 0.6).powi(2)) / 0.02).exp());
            let edge = i == 0 || j == 0 || i == side - 1 || j == side - 1;
            fixed.push(edge && !losses);
            area.push(if edge && losses { 2.0 / dx } else { 0.0 });
        }
    }
    HeatSetup {
        points,
        dim: 2,
        h: vec![1.2 * dx],
        options: StencilOptions::default(),
        form,
        rho: vec![1.0],
        cp: vec![1.0],
        conductivity: vec![1.0],
        initial,
        conversion: vec![0.0],
        reaction: reaction.then_some(Reaction {
            heat: 10.0,
            k0: 50.0,
            activation: 2e4,
            order: 1.0,
        }),
        fixed,
        area_per_volume: if losses { area } else { vec![] },
        losses: Losses {
            h_conv: vec![if losses { 5.0 } else { 0.0 }],
            emissivity: vec![if losses { 0.5 } else { 0.0 }],
            ambient: 300.0,
        },
    }
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// March `steps` steps on `threads` threads, either fused (`advance`) or one
/// step at a time; returns (temperature bits, conversion bits, released, lost).
fn march(s: &HeatSetup, threads: usize, steps: u64, fused: bool) -> (Vec<u64>, Vec<u64>, u64, u64) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut solver = HeatSolver::new(s.clone()).unwrap();
        let dt = 0.5 * solver.gershgorin_dt();
        if fused {
            solver.advance(Integrator::ForwardEuler, dt, steps).unwrap();
        } else {
            for _ in 0..steps {
                solver.step(dt).unwrap();
            }
        }
        assert_eq!(solver.steps, steps);
        (
            bits(solver.temperature()),
            bits(solver.conversion()),
            solver.released.to_bits(),
            solver.lost.to_bits(),
        )
    })
}

#[test]
fn multi_step_kernel_equals_single_steps_bitwise() {
    // 150^2 = 22500 particles, bandwidth ~ 2 rows of the lattice (302): one
    // thread fuses 4 steps per pass (7 = 4 + 3), two threads 3 (halos of
    // 2 bandwidths), three threads 2 (their blocks are too short for more)
    for form in [ConductionForm::Brookshaw, ConductionForm::Msph] {
        let s = setup(150, form, false, false);
        let single = march(&s, 1, 7, false);
        for threads in [1, 2, 3] {
            assert_eq!(
                march(&s, threads, 7, true),
                single,
                "{form:?}, {threads} threads"
            );
            assert_eq!(
                march(&s, threads, 7, false),
                single,
                "{form:?}, {threads} threads"
            );
        }
        // and it did conduct: the hot spot cooled
        let t: Vec<f64> = single.0.iter().map(|b| f64::from_bits(*b)).collect();
        let peak = t.iter().cloned().fold(0.0, f64::max);
        assert!(peak < 799.0 && peak > 300.0, "peak {peak}");
    }
}

#[test]
fn fused_step_with_sources_is_thread_independent() {
    for (reaction, losses) in [(true, false), (false, true), (true, true)] {
        let s = setup(120, ConductionForm::Brookshaw, reaction, losses);
        let one = march(&s, 1, 5, true);
        assert_eq!(
            march(&s, 2, 5, true),
            one,
            "reaction {reaction}, losses {losses}"
        );
        assert_eq!(
            march(&s, 2, 5, false),
            one,
            "reaction {reaction}, losses {losses}"
        );
        if reaction {
            assert!(f64::from_bits(one.2) > 0.0, "heat released");
        }
        if losses {
            assert!(f64::from_bits(one.3) > 0.0, "heat lost");
        }
    }
}

#[test]
fn fused_pass_reports_the_failing_step() {
    // an explicit step far above the stable limit blows up; the error names
    // the first step and particle whose temperature left (0, inf)
    let s = setup(60, ConductionForm::Brookshaw, false, false);
    let mut a = HeatSolver::new(s.clone()).unwrap();
    let dt = 50.0 * a.gershgorin_dt();
    let fused = a.advance(Integrator::ForwardEuler, dt, 400).unwrap_err();
    let mut b = HeatSolver::new(s).unwrap();
    let single = (0..400).find_map(|_| b.step(dt).err()).unwrap();
    assert_eq!(format!("{fused}"), format!("{single}"));
    assert_eq!(a.steps, b.steps);
}
