//! Stability of the Laplacians as time-stepping operators (issue 4): the
//! default (M-matrix) form has no growing mode for h/dx in 1.0-2.5 on lattice,
//! jittered and random clouds, planar and axisymmetric (axis included), with
//! Dirichlet particles held fixed; forward Euler at 0.9 of the reported stable
//! step stays bounded for 10,000 steps. The paper's direct MSPH form is
//! reported unstable where it is.

use rayon::prelude::*;
use shsph::operators::{Geometry, LaplacianForm, StencilOptions, Stencils};
use shsph::spectrum;

use crate::common::{jittered, lattice, random};

const RATIOS: [f64; 9] = [1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.75, 2.0, 2.5];

fn cloud(kind: &str, n: usize) -> Vec<f64> {
    let dx = 1.0 / (n - 1) as f64;
    match kind {
        "lattice" => lattice(n, dx),
        "jittered" => jittered(n, dx, 0.3, 7),
        _ => random(n * n, 2, 1.0, 11),
    }
}

fn operator(
    pts: &[f64],
    ratio: f64,
    n: usize,
    geometry: Geometry,
    form: LaplacianForm,
) -> Stencils {
    let dx = 1.0 / (n - 1) as f64;
    // random clouds: h relative to the mean spacing, a little larger to keep B regular
    Stencils::build(
        pts,
        2,
        &[ratio * dx],
        None,
        StencilOptions {
            geometry,
            laplacian_form: form,
            derivatives: false,
            ..Default::default()
        },
    )
    .unwrap()
}

/// Dirichlet particles: the outer ring of the unit square except the axis side
/// (r = 0, where the axisymmetric operator applies its axis limit).
fn fixed(pts: &[f64], dx: f64) -> Vec<bool> {
    pts.chunks(2)
        .map(|p| p[0] > 1.0 - 0.5 * dx || p[1] < 0.5 * dx || p[1] > 1.0 - 0.5 * dx)
        .collect()
}

fn forward_euler_bounded(ops: &Stencils, fixed: &[bool], dt: f64, steps: usize) -> f64 {
    let n = ops.len();
    let mut t: Vec<f64> = (0..n)
        .map(|i| {
            if fixed[i] {
                0.0
            } else {
                ((i * 7919) % 13) as f64 / 13.0
            }
        })
        .collect();
    let mut lap = vec![0.0; n];
    let start = t.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    for _ in 0..steps {
        ops.laplacian_into(&t, &mut lap).unwrap();
        for i in 0..n {
            if !fixed[i] {
                t[i] += dt * lap[i];
            }
        }
    }
    t.iter().fold(0.0f64, |m, x| m.max(x.abs())) / start
}

#[test]
fn default_laplacian_has_no_growing_mode() {
    let n = 13;
    let dx = 1.0 / (n - 1) as f64;
    for kind in ["lattice", "jittered", "random"] {
        let pts = cloud(kind, n);
        let fx = fixed(&pts, dx);
        let free: Vec<bool> = fx.iter().map(|f| !f).collect();
        for geometry in [Geometry::Planar, Geometry::Axisymmetric] {
            // r >= 0: fold the cloud onto r >= 0 and put the jittered lattice's
            // first column exactly on the axis
            let pts: Vec<f64> = if geometry == Geometry::Axisymmetric {
                pts.chunks(2)
                    .enumerate()
                    .flat_map(|(i, p)| {
                        let r = if kind == "jittered" && i % n == 0 {
                            0.0
                        } else {
                            p[0].abs()
                        };
                        [r, p[1]]
                    })
                    .collect()
            } else {
                pts.clone()
            };
            RATIOS.par_iter().for_each(|&ratio| {
                let ratio = if kind == "random" { ratio + 0.5 } else { ratio };
                let ops = operator(&pts, ratio, n, geometry, LaplacianForm::Positive);
                let s = spectrum::estimate(&ops.neighbours, &ops.laplacian, &free);
                let scale = s.spectral_radius;
                // Gershgorin alone proves it (what the implicit integrators rely on)
                let (real, radius) = spectrum::gershgorin(&ops.neighbours, &ops.laplacian, &free);
                assert!(
                    real <= 1e-12 * radius && radius >= scale * (1.0 - 1e-9),
                    "{kind} {geometry:?} h/dx {ratio}: Gershgorin {real:e} of {radius:e}"
                );
                assert!(
                    s.max_real <= 1e-10 * scale,
                    "{kind} {geometry:?} h/dx {ratio}: {}",
                    s.max_real
                );
                assert!(s.stable_dt.is_finite() && s.stable_dt > 0.0);
                let growth = forward_euler_bounded(&ops, &fx, 0.9 * s.stable_dt, 10_000);
                assert!(
                    growth <= 1.0 + 1e-9,
                    "{kind} {geometry:?} h/dx {ratio}: grew by {growth}"
                );
            });
        }
    }
}

#[test]
fn direct_msph_form_is_reported_unstable_where_it_is() {
    let n = 17;
    let pts = lattice(n, 1.0 / (n - 1) as f64);
    let free = vec![true; n * n];
    let mut unstable = Vec::new();
    for ratio in RATIOS {
        let ops = operator(&pts, ratio, n, Geometry::Planar, LaplacianForm::Msph);
        let s = spectrum::estimate(&ops.neighbours, &ops.laplacian, &free);
        if s.max_real > 1e-6 * s.spectral_radius {
            assert!(!s.mode_particles.is_empty());
            // a growing mode is never excluded by the Gershgorin bound
            let (real, radius) = spectrum::gershgorin(&ops.neighbours, &ops.laplacian, &free);
            assert!(
                real >= s.max_real && real > 1e-12 * radius,
                "h/dx {ratio}: {real:e}"
            );
            unstable.push(ratio);
        }
        println!(
            "msph h/dx {ratio}: max Re {:.3e}, radius {:.3e}",
            s.max_real, s.spectral_radius
        );
    }
    // the measurements: growing modes for h/dx = 1.5-1.8 and 1.85-2.5
    for r in [1.75, 2.0, 2.5] {
        assert!(
            unstable.contains(&r),
            "h/dx {r} should be unstable: {unstable:?}"
        );
    }
}
