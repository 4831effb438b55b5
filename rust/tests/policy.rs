//! The ill-conditioning policy and input validation.

use shsph::operators::{IllConditionedPolicy, StencilOptions, Stencils};
use shsph::CoreError;

use crate::common::lattice;

#[test]
fn too_few_neighbours_is_an_error_naming_the_particle() {
    // h so small that every particle sees only itself
    let pts = lattice(5, 1.0);
    let err = Stencils::build(&pts, 2, &[0.1], None, StencilOptions::default()).unwrap_err();
    match err {
        CoreError::IllConditioned {
            particle,
            neighbours,
            condition_number,
            ..
        } => {
            assert_eq!(particle, 0);
            assert_eq!(neighbours, 1);
            assert!(condition_number.is_infinite());
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn collinear_points_are_singular_and_fall_back() {
    // points on a line: the 2D order-2 system is singular, order 1 too; Shepard remains
    let pts: Vec<f64> = (0..20).flat_map(|i| [i as f64 * 0.1, 0.0]).collect();
    let err = Stencils::build(&pts, 2, &[0.15], None, StencilOptions::default()).unwrap_err();
    assert!(
        matches!(err, CoreError::IllConditioned { particle: 0, .. }),
        "{err:?}"
    );
    let ops = Stencils::build(
        &pts,
        2,
        &[0.15],
        None,
        StencilOptions {
            policy: IllConditionedPolicy::Fallback,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(ops.diagnostics.order_used.iter().all(|&o| o == 0));
    // Shepard reproduces constants
    let d = ops.derivatives(&[3.5; 20]).unwrap();
    assert!(d[0].iter().all(|v| (v - 3.5).abs() < 1e-12));
    assert!(d[1].iter().all(|v| *v == 0.0));
}

#[test]
fn fallback_to_order_one_where_the_hessian_is_undetermined() {
    // a corner particle with exactly 3 neighbours (itself + 2) cannot do order 2 or
    // even order 1 well; a lattice with a tiny h near one corner falls back per particle
    let mut pts = lattice(12, 0.1);
    pts.extend_from_slice(&[2.0, 2.0, 2.05, 2.0, 2.0, 2.05]); // an isolated triangle
    let opts = StencilOptions {
        policy: IllConditionedPolicy::Fallback,
        ..Default::default()
    };
    let ops = Stencils::build(&pts, 2, &[0.12], None, opts).unwrap();
    let n = pts.len() / 2;
    let used = &ops.diagnostics.order_used;
    assert!(used[..n - 3].iter().all(|&o| o == 2));
    assert!(
        used[n - 3..].iter().all(|&o| o == 1),
        "{:?}",
        &used[n - 3..]
    );
    // an order-1 stencil reproduces linear fields exactly
    let f: Vec<f64> = (0..n)
        .map(|i| 1.0 + 2.0 * pts[2 * i] - pts[2 * i + 1])
        .collect();
    let d = ops.derivatives(&f).unwrap();
    #[allow(clippy::needless_range_loop)] // one particle's f_x, f_y, f_xx at a time
    for i in n - 3..n {
        assert!((d[1][i] - 2.0).abs() < 1e-9 && (d[2][i] + 1.0).abs() < 1e-9);
        assert_eq!(d[3][i], 0.0);
    }
}

#[test]
fn condition_threshold_is_applied() {
    let pts = lattice(10, 0.1);
    let ok = Stencils::build(&pts, 2, &[0.12], None, StencilOptions::default()).unwrap();
    let worst = ok
        .diagnostics
        .condition_number
        .iter()
        .cloned()
        .fold(0.0, f64::max);
    let best = ok
        .diagnostics
        .condition_number
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min);
    assert!(best >= 1.0 && worst.is_finite());
    let strict = StencilOptions {
        max_condition: (best * worst).sqrt().max(1.0 + 1e-9),
        ..Default::default()
    };
    let err = Stencils::build(&pts, 2, &[0.12], None, strict).unwrap_err();
    assert!(matches!(err, CoreError::IllConditioned { .. }));
}

#[test]
fn bad_inputs_name_the_field() {
    let pts = lattice(4, 0.1);
    let o = StencilOptions::default();
    let field = |e: CoreError| match e {
        CoreError::Input { field, .. } => field,
        other => panic!("{other:?}"),
    };
    assert_eq!(
        field(Stencils::build(&[], 2, &[0.1], None, o).unwrap_err()),
        "points"
    );
    let mut nan = pts.clone();
    nan[5] = f64::NAN;
    assert_eq!(
        field(Stencils::build(&nan, 2, &[0.1], None, o).unwrap_err()),
        "points[2, 1]"
    );
    assert_eq!(
        field(Stencils::build(&pts, 2, &[-1.0], None, o).unwrap_err()),
        "h"
    );
    assert_eq!(
        field(Stencils::build(&pts, 2, &[0.1, 0.2], None, o).unwrap_err()),
        "h"
    );
    let mut hs = vec![0.2; 16];
    hs[3] = 0.0;
    assert_eq!(
        field(Stencils::build(&pts, 2, &hs, None, o).unwrap_err()),
        "h[3]"
    );
    let mut v = vec![0.01; 16];
    v[7] = f64::INFINITY;
    assert_eq!(
        field(Stencils::build(&pts, 2, &[0.2], Some(&v), o).unwrap_err()),
        "volumes[7]"
    );
    assert_eq!(
        field(Stencils::build(&pts, 4, &[0.2], None, o).unwrap_err()),
        "points"
    );
    let o1 = StencilOptions { order: 3, ..o };
    assert_eq!(
        field(Stencils::build(&pts, 2, &[0.2], None, o1).unwrap_err()),
        "order"
    );
    let ops = Stencils::build(&pts, 2, &[0.2], None, o).unwrap();
    assert_eq!(field(ops.derivatives(&[1.0; 3]).unwrap_err()), "values");
    let mut vals = vec![1.0; 16];
    vals[2] = f64::NAN;
    assert_eq!(field(ops.laplacian(&vals).unwrap_err()), "values[2]");
    let neg: Vec<f64> = pts.iter().map(|x| x - 0.05).collect();
    let axi = StencilOptions {
        geometry: shsph::Geometry::Axisymmetric,
        ..o
    };
    assert_eq!(
        field(Stencils::build(&neg, 2, &[0.2], None, axi).unwrap_err()),
        "points[0, 0]"
    );
}

#[test]
fn stencils_identical_for_one_and_two_threads() {
    let pts = crate::common::jittered(60, 0.01, 0.3, 2);
    let build = |t: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .unwrap()
            .install(|| {
                Stencils::build(&pts, 2, &[0.013], None, StencilOptions::default()).unwrap()
            })
    };
    let (a, b) = (build(1), build(2));
    assert_eq!(a.weights, b.weights);
    assert_eq!(a.laplacian, b.laplacian);
    let f: Vec<f64> = (0..3600).map(|i| (i as f64 * 0.37).sin()).collect();
    assert_eq!(a.laplacian(&f).unwrap(), b.laplacian(&f).unwrap());
}

/// Rows left out of a build (a heat solver's Dirichlet particles) are zero,
/// with NaN diagnostics, and every other row has the full build's bits.
#[test]
fn skipped_rows_are_zero_and_the_rest_keep_their_bits() {
    let pts = lattice(13, 0.1);
    let n = pts.len() / 2;
    let skip: Vec<bool> = (0..n).map(|i| i % 3 == 1 || i < 5).collect();
    let forms = [
        shsph::operators::LaplacianForm::Positive,
        shsph::operators::LaplacianForm::Msph,
    ];
    for form in forms {
        let opts = StencilOptions {
            laplacian_form: form,
            ..Default::default()
        };
        let full = Stencils::build(&pts, 2, &[0.12], None, opts).unwrap();
        let part = Stencils::build_rows(&pts, 2, &[0.12], None, opts, Some(&skip)).unwrap();
        assert_eq!(part.neighbours.indices(), full.neighbours.indices());
        assert_eq!(part.volumes, full.volumes);
        let off = full.neighbours.offsets();
        for i in 0..n {
            let (s, e) = (off[i], off[i + 1]);
            let bits = |w: &[f64]| w.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            if skip[i] {
                assert!(
                    part.laplacian[s..e].iter().all(|&w| w == 0.0),
                    "{form:?} row {i}"
                );
                assert!(part.weights[s * 6..e * 6].iter().all(|&w| w == 0.0));
                assert!(part.diagnostics.condition_number[i].is_nan());
                assert!(part.diagnostics.laplacian_residual[i].is_nan());
            } else {
                assert_eq!(
                    bits(&part.laplacian[s..e]),
                    bits(&full.laplacian[s..e]),
                    "{form:?} row {i}"
                );
                assert_eq!(
                    bits(&part.weights[s * 6..e * 6]),
                    bits(&full.weights[s * 6..e * 6])
                );
                assert_eq!(
                    part.diagnostics.condition_number[i].to_bits(),
                    full.diagnostics.condition_number[i].to_bits()
                );
            }
        }
    }
    let err = Stencils::build_rows(
        &pts,
        2,
        &[0.12],
        None,
        StencilOptions::default(),
        Some(&skip[1..]),
    )
    .unwrap_err();
    assert!(err.to_string().contains("skip"), "{err}");
}

/// A row that cannot be solved fails the build unless it is left out.
#[test]
fn a_skipped_row_cannot_fail_the_build() {
    let mut pts = lattice(6, 0.1);
    pts.extend_from_slice(&[5.0, 5.0]); // far from everyone: itself only
    let n = pts.len() / 2;
    let err = Stencils::build(&pts, 2, &[0.12], None, StencilOptions::default()).unwrap_err();
    assert!(
        matches!(err, CoreError::IllConditioned { particle, .. } if particle == n - 1),
        "{err:?}"
    );
    let skip: Vec<bool> = (0..n).map(|i| i == n - 1).collect();
    let opts = StencilOptions {
        laplacian_form: shsph::operators::LaplacianForm::Msph,
        ..Default::default()
    };
    let part = Stencils::build_rows(&pts, 2, &[0.12], None, opts, Some(&skip)).unwrap();
    assert_eq!(part.laplacian[part.neighbours.offsets()[n - 1]], 0.0);
}
