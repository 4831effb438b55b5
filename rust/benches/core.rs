//! `cargo bench --bench core [-- N]`: phase timings of the stencil build and
//! the Laplacian apply on a 2D lattice (h = 1.2 dx, 21 neighbours), 1 and 2
//! threads, median of 5. A command, not a test: it asserts nothing.
//! Modes (`-- N MODE`): `msph`, `neighbours [jitter]`, `phases`, `step`, `solve`.

use std::time::Instant;

use shsph::cloud::Cloud;
use shsph::kernel::{Kernel, KernelKind};
use shsph::operators::{StencilOptions, Stencils};

fn median(mut f: impl FnMut() -> f64) -> f64 {
    let mut t: Vec<f64> = (0..5).map(|_| f()).collect();
    t.sort_by(f64::total_cmp);
    t[2]
}

fn timed<T>(f: impl FnOnce() -> T) -> (f64, T) {
    let t0 = Instant::now();
    let out = f();
    (t0.elapsed().as_secs_f64(), out)
}

fn main() {
    let n_target: usize = std::env::args()
        .filter_map(|a| a.parse().ok())
        .next()
        .unwrap_or(1_000_000);
    let side = (n_target as f64).sqrt().round() as usize;
    let dx = 1.0 / (side - 1) as f64;
    let mut pts = Vec::with_capacity(2 * side * side);
    for j in 0..side {
        for i in 0..side {
            pts.push(i as f64 * dx);
            pts.push(j as f64 * dx);
        }
    }
    if std::env::args().any(|a| a == "jitter") {
        // a jittered lattice (+-0.3 dx), to see the branchy costs a lattice hides
        let mut state = 12345u64;
        for x in pts.iter_mut() {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            *x += 0.6 * dx * ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
        }
    }
    let n = side * side;
    let h = [1.2 * dx];
    let f: Vec<f64> = (0..n).map(|i| (pts[2 * i] * 3.0).sin()).collect();
    println!("N = {n}");
    if std::env::args().any(|a| a == "msph") {
        // only the MSPH-Laplacian build, 2 threads (for a profiler)
        let t = median(|| {
            timed(|| {
                let opts = StencilOptions {
                    derivatives: false,
                    laplacian_form: shsph::operators::LaplacianForm::Msph,
                    ..Default::default()
                };
                Stencils::build(&pts, 2, &h, None, opts).unwrap()
            })
            .0
        });
        println!("build(msph laplacian) {:.2e}/s", n as f64 / t);
        return;
    }
    if std::env::args().any(|a| a == "neighbours") {
        // only the neighbour search, 1 and 2 threads
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let cloud = Cloud::<2>::from_flat(&pts, &h).unwrap();
            let t = pool.install(|| median(|| timed(|| cloud.neighbours().unwrap()).0));
            println!("threads {threads}: neighbours {:.2e}/s", n as f64 / t);
        }
        return;
    }
    if std::env::args().any(|a| a == "phases") {
        phases(&pts, h[0]);
        return;
    }
    if std::env::args().any(|a| a == "step") {
        step(&pts, side, h[0]);
        return;
    }
    solve_phases(&pts, h[0]);
    if std::env::args().any(|a| a == "solve") {
        return;
    }
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let cloud = Cloud::<2>::from_flat(&pts, &h).unwrap();
            let kernel = Kernel::new(KernelKind::RevisedGaussian, 2).unwrap();
            let t_nb = median(|| timed(|| cloud.neighbours().unwrap()).0);
            let nbrs = cloud.neighbours().unwrap();
            let t_vol = median(|| timed(|| cloud.estimate_volumes(&kernel, &nbrs)).0);
            let lap_only = StencilOptions {
                derivatives: false,
                ..Default::default()
            };
            let t_lap =
                median(|| timed(|| Stencils::build(&pts, 2, &h, None, lap_only).unwrap()).0);
            let msph_only = StencilOptions {
                derivatives: false,
                laplacian_form: shsph::operators::LaplacianForm::Msph,
                ..Default::default()
            };
            let t_msph =
                median(|| timed(|| Stencils::build(&pts, 2, &h, None, msph_only).unwrap()).0);
            let t_all = median(|| {
                timed(|| Stencils::build(&pts, 2, &h, None, StencilOptions::default()).unwrap()).0
            });
            let ops = Stencils::build(&pts, 2, &h, None, lap_only).unwrap();
            let mut out = vec![0.0; n];
            let t_apply = median(|| timed(|| ops.laplacian_into(&f, &mut out).unwrap()).0);
            let per = |t: f64| n as f64 / t;
            println!(
                "threads {threads}: neighbours {:.2e}/s, volumes {:.2e}/s, build(msph laplacian) \
                 {:.2e}/s, build(default laplacian) {:.2e}/s, build(all) {:.2e}/s, apply {:.2e} \
                 updates/s, {:.0} B/particle",
                per(t_nb),
                per(t_vol),
                per(t_msph),
                per(t_lap),
                per(t_all),
                per(t_apply),
                ops.memory_bytes() as f64 / n as f64
            );
        });
    }
}

/// The MSPH-Laplacian build's phases, one timing each, on 1 and 2 threads
/// alternated twice (for N = 1e7, where a median of five is minutes): the
/// validated copy of the cloud, the neighbour search, the volumes and the
/// whole build (the rest of it: the moment solves and the assembly).
fn phases(pts: &[f64], h: f64) {
    let n = pts.len() / 2;
    // minor page faults of this process so far (Linux; 0 elsewhere)
    let faults = || -> f64 {
        std::fs::read_to_string("/proc/self/stat")
            .ok()
            .and_then(|s| {
                let rest = s.rsplit_once(") ")?.1.to_string();
                rest.split_whitespace().nth(7)?.parse().ok()
            })
            .unwrap_or(0.0)
    };
    // CPU seconds of every thread of this process so far (Linux schedstat, ns; 0 elsewhere)
    let cpu = || -> f64 {
        let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
            return 0.0;
        };
        tasks
            .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok())
            .filter_map(|s| s.split_whitespace().next()?.parse::<f64>().ok())
            .sum::<f64>()
            * 1e-9
    };
    // (page faults, CPU seconds) at one instant
    let probe = || (faults(), cpu());
    // both pools made once and kept: a dropped pool's threads exit while the
    // next one runs, and their CPU time would leave the sum above
    let pools = [1, 2].map(|t| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .unwrap()
    });
    for threads in [1, 2, 1, 2] {
        pools[threads - 1].install(|| {
            let p0 = probe();
            let (t_cloud, cloud) = timed(|| Cloud::<2>::from_flat(pts, &[h]).unwrap());
            let p1 = probe();
            let kernel = Kernel::new(KernelKind::RevisedGaussian, 2).unwrap();
            let (t_nb, nbrs) = timed(|| cloud.neighbours().unwrap());
            let p2 = probe();
            let (t_vol, vols) = timed(|| cloud.estimate_volumes(&kernel, &nbrs));
            let p3 = probe();
            drop((cloud, nbrs, vols));
            let opts = StencilOptions {
                derivatives: false,
                laplacian_form: shsph::operators::LaplacianForm::Msph,
                ..Default::default()
            };
            let p4 = probe();
            let (t_all, ops) = timed(|| Stencils::build(pts, 2, &[h], None, opts).unwrap());
            let p5 = probe();
            let (t_drop, _) = timed(|| drop(ops));
            // 4 KiB pages faulted in per particle, as bytes
            let b = |df: f64| 4096.0 * df / n as f64;
            println!(
                "  fresh memory touched, bytes/particle: cloud {:.0}, neighbours {:.0}, volumes {:.0}, whole build {:.0}",
                b(p1.0 - p0.0),
                b(p2.0 - p1.0),
                b(p3.0 - p2.0),
                b(p5.0 - p4.0)
            );
            println!(
                "threads {threads}: cloud {t_cloud:.3} s, neighbours {t_nb:.3} s, volumes \
                 {t_vol:.3} s, whole build {t_all:.3} s ({:.2e}/s; the rest {:.3} s), drop {t_drop:.3} s",
                n as f64 / t_all,
                t_all - t_cloud - t_nb - t_vol
            );
            // CPU seconds per wall second in each phase: how many cores it kept busy
            println!(
                "  cores busy: cloud {:.2}, neighbours {:.2}, volumes {:.2}, whole build {:.2}",
                (p1.1 - p0.1) / t_cloud,
                (p2.1 - p1.1) / t_nb,
                (p3.1 - p2.1) / t_vol,
                (p5.1 - p4.1) / t_all
            );
        });
    }
}

/// Forward-Euler heat steps (MSPH Laplacian, fixed edges: the speed bench's
/// case), 1 and 2 threads, 20 steps per timing, alternated to see drift.
fn step(pts: &[f64], side: usize, h: f64) {
    use shsph::conduction::ConductionForm;
    use shsph::heat::{HeatSetup, HeatSolver, Integrator, Losses};
    let n = side * side;
    let fixed: Vec<bool> = (0..n)
        .map(|k| {
            let (i, j) = (k % side, k / side);
            i == 0 || j == 0 || i == side - 1 || j == side - 1
        })
        .collect();
    let initial: Vec<f64> = (0..n)
        .map(|k| {
            let (x, y) = (pts[2 * k], pts[2 * k + 1]);
            1.0 + (std::f64::consts::PI * x).sin() * (std::f64::consts::PI * y).sin()
        })
        .collect();
    let setup = HeatSetup {
        points: pts.to_vec(),
        dim: 2,
        h: vec![h],
        options: StencilOptions {
            derivatives: false,
            laplacian_form: shsph::operators::LaplacianForm::Msph,
            ..Default::default()
        },
        form: ConductionForm::Msph,
        rho: vec![1.0],
        cp: vec![1.0],
        conductivity: vec![1.0],
        initial,
        conversion: vec![0.0],
        reaction: None,
        fixed,
        area_per_volume: vec![],
        losses: Losses {
            h_conv: vec![0.0],
            emissivity: vec![0.0],
            ambient: 300.0,
        },
    };
    let mut solver = HeatSolver::new(setup).unwrap();
    let dt = 0.25 * solver.gershgorin_dt();
    let steps: u64 = std::env::var("STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    for threads in [1, 2, 1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let t = pool.install(|| {
            median(|| timed(|| solver.advance(Integrator::ForwardEuler, dt, steps).unwrap()).0)
        });
        println!(
            "threads {threads}: step {:.3e} updates/s",
            (n as u64 * steps) as f64 / t
        );
    }
}

/// Per-phase cost of the moment solve on one thread (ns per particle).
#[allow(dead_code)]
pub fn solve_phases(pts: &[f64], h: f64) {
    use nalgebra::SMatrix;
    use shsph::moments::{self, Neighbourhood};
    let cloud = Cloud::<2>::from_flat(pts, &[h]).unwrap();
    let kernel = Kernel::new(KernelKind::RevisedGaussian, 2).unwrap();
    let nbrs = cloud.neighbours().unwrap();
    let vols = cloud.estimate_volumes(&kernel, &nbrs);
    let n = cloud.len();
    let mut scratch = moments::Scratch::<6>::default();
    let mut out = vec![0.0; 64];
    let t0 = Instant::now();
    let mut acc = 0.0;
    for i in 0..n {
        let nb = Neighbourhood::of(&cloud, &nbrs, &vols, i);
        let (c, inv) = moments::solve::<2, 6>(&kernel, &nb, 1e8, &mut scratch).unwrap();
        moments::combined_into(&inv[3], &scratch.psi, &mut out);
        acc += c + out[0];
    }
    let t_solve = t0.elapsed().as_secs_f64() / n as f64 * 1e9;
    let mut lanes_scratch = moments::lanes::LaneScratch::<6, 4>::default();
    let t2 = Instant::now();
    for g in (0..n).step_by(moments::lanes::LANES) {
        let nbs: Vec<_> = (g..(g + moments::lanes::LANES).min(n))
            .map(|i| Neighbourhood::of(&cloud, &nbrs, &vols, i))
            .collect();
        let solved = moments::lanes::solve::<shsph::lane::Portable<4>, 4, 2, 6>(
            &kernel,
            &nbs,
            1e8,
            &mut lanes_scratch,
        );
        for (l, r) in solved.iter().enumerate().take(nbs.len()) {
            let (c, inv) = r.unwrap();
            let psi: Vec<[f64; 6]> = (0..nbs[l].neighbours.len())
                .map(|t| lanes_scratch.at(t, l))
                .collect();
            moments::combined_into(&inv[3], &psi, &mut out);
            acc += c + out[0];
        }
    }
    let t_lanes = t2.elapsed().as_secs_f64() / n as f64 * 1e9;
    let m = SMatrix::<f64, 6, 6>::from_fn(|i, j| {
        if i == j {
            4.0
        } else {
            1.0 / (1.0 + i as f64 + j as f64)
        }
    });
    let t1 = Instant::now();
    for k in 0..n {
        let mut mk = m;
        mk[(0, 0)] += k as f64 * 1e-9;
        acc += mk.lu().try_inverse().unwrap()[(1, 1)];
    }
    let t_lu = t1.elapsed().as_secs_f64() / n as f64 * 1e9;
    println!(
        "one thread (portable): solve+laplacian {t_solve:.0} ns/particle one at a time, \
         {t_lanes:.0} ns four per lane set; a 6x6 LU inverse {t_lu:.0} ns ({acc:.1})"
    );
}
