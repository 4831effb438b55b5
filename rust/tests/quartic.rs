//! The quartic Laplacian: exact for every polynomial of degree <= 4 where its
//! fit is accepted (interiors, the axis), the M-matrix row elsewhere.

use shsph::operators::{Geometry, LaplacianForm, StencilOptions, Stencils};

use crate::common::{jittered, lattice};

const QUARTIC: StencilOptions = StencilOptions {
    laplacian_form: LaplacianForm::Quartic,
    derivatives: false,
    ..StencilOptions::DEFAULT
};

/// A planar quartic with its Laplacian, from its coefficients of x^a y^b (a + b <= 4).
fn planar(c: &[f64; 15], x: f64, y: f64) -> (f64, f64) {
    let mut f = 0.0;
    let mut lap = 0.0;
    let mut k = 0;
    for t in 0..=4i32 {
        for a in 0..=t {
            let b = t - a;
            f += c[k] * x.powi(a) * y.powi(b);
            if a >= 2 {
                lap += c[k] * (a * (a - 1)) as f64 * x.powi(a - 2) * y.powi(b);
            }
            if b >= 2 {
                lap += c[k] * (b * (b - 1)) as f64 * x.powi(a) * y.powi(b - 2);
            }
            k += 1;
        }
    }
    (f, lap)
}

/// An axisymmetric quartic even in r (r^0, r^2, r^4 times powers of z) with
/// `f_rr + f_r / r + f_zz` (on the axis `2 f_rr + f_zz`, the same polynomial).
fn even_in_r(c: &[f64; 9], r: f64, z: f64) -> (f64, f64) {
    let terms = [
        (0, 0),
        (0, 1),
        (0, 2),
        (0, 3),
        (0, 4),
        (2, 0),
        (2, 1),
        (2, 2),
        (4, 0),
    ];
    let (mut f, mut lap) = (0.0, 0.0);
    for (&(a, b), &ck) in terms.iter().zip(c) {
        f += ck * r.powi(a) * z.powi(b);
        // r^a: (r^a)_rr + (r^a)_r / r = a^2 r^(a-2)
        if a >= 2 {
            lap += ck * (a * a) as f64 * r.powi(a - 2) * z.powi(b);
        }
        if b >= 2 {
            lap += ck * (b * (b - 1)) as f64 * r.powi(a) * z.powi(b - 2);
        }
    }
    (f, lap)
}

const C15: [f64; 15] = [
    0.7, -1.2, 0.4, 2.0, -0.6, 1.1, 0.3, -0.9, 1.7, -0.2, 0.8, -1.4, 0.5, 0.9, -0.7,
];

/// max |L f - lap f| / max |lap f| over the particles `at`.
fn worst(ops: &Stencils, f: &[f64], lap: &[f64], at: impl Iterator<Item = usize>) -> f64 {
    let got = ops.laplacian(f).unwrap();
    let scale = lap.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    at.map(|i| (got[i] - lap[i]).abs()).fold(0.0, f64::max) / scale
}

#[test]
fn interior_rows_reproduce_quartics_and_the_others_are_the_default_rows() {
    let side = 21;
    let dx = 1.0 / (side - 1) as f64;
    for (name, pts, ratio) in [
        ("lattice", lattice(side, dx), 1.6),
        ("jittered", jittered(side, dx, 0.2, 3), 1.8),
    ] {
        let h = ratio * dx;
        let ops = Stencils::build(&pts, 2, &[h], None, QUARTIC).unwrap();
        let n = pts.len() / 2;
        let (x, y) = (|i: usize| pts[2 * i], |i: usize| pts[2 * i + 1]);
        let (f, lap): (Vec<f64>, Vec<f64>) = (0..n).map(|i| planar(&C15, x(i), y(i))).unzip();
        // a full support (2h) inside the cloud
        let lo = -0.1 * dx + 2.0 * h;
        let hi = 1.0 + 0.1 * dx - 2.0 * h;
        let inside = |i: &usize| (lo..=hi).contains(&x(*i)) && (lo..=hi).contains(&y(*i));
        let e = worst(&ops, &f, &lap, (0..n).filter(inside));
        assert!(e < 1e-9, "{name}: quartic error {e:e}");
        // every other row is the default (M-matrix) one, bit for bit
        let default = Stencils::build(&pts, 2, &[h], None, DEFAULT).unwrap();
        let got = ops.laplacian(&f).unwrap();
        let scale = lap.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let mut fallbacks = 0;
        for i in 0..n {
            if (got[i] - lap[i]).abs() > 1e-9 * scale {
                assert_eq!(row(&ops, i), row(&default, i), "{name}: particle {i}");
                fallbacks += 1;
            }
        }
        // the edges' one-sided fits: some refused, not all
        assert!(fallbacks > 0 && fallbacks < 4 * side, "{name}: {fallbacks}");
    }
}

const DEFAULT: StencilOptions = StencilOptions {
    laplacian_form: LaplacianForm::Positive,
    ..QUARTIC
};

/// Particle i's Laplacian weights.
fn row(s: &Stencils, i: usize) -> Vec<f64> {
    let o = s.neighbours.offsets();
    s.laplacian[o[i]..o[i + 1]].to_vec()
}

#[test]
fn a_corner_takes_the_m_matrix_row() {
    // a corner's quarter-disc fit is refused (its row would be far from
    // dominant): the corner's stencil is the default one, bit for bit
    let side = 15;
    let dx = 1.0 / (side - 1) as f64;
    let pts = lattice(side, dx);
    let quartic = Stencils::build(&pts, 2, &[1.6 * dx], None, QUARTIC).unwrap();
    let default = Stencils::build(&pts, 2, &[1.6 * dx], None, DEFAULT).unwrap();
    assert_eq!(row(&quartic, 0), row(&default, 0));
    // and an interior row is not the default one
    let mid = side * (side / 2) + side / 2;
    assert_ne!(row(&quartic, mid), row(&default, mid));
}

#[test]
fn axisymmetric_rows_reproduce_even_quartics_on_and_off_the_axis() {
    let side = 21;
    let dx = 1.0 / (side - 1) as f64;
    for (name, pts) in [
        ("lattice", lattice(side, dx)),
        ("jittered", {
            // jittered, but the axis column kept on the axis (r = 0) and r >= 0
            let mut p = jittered(side, dx, 0.2, 8);
            for k in 0..p.len() / 2 {
                if k % side == 0 {
                    p[2 * k] = 0.0;
                } else {
                    p[2 * k] = p[2 * k].abs();
                }
            }
            p
        }),
    ] {
        let h = 1.8 * dx;
        let ops = Stencils::build(
            &pts,
            2,
            &[h],
            None,
            StencilOptions {
                geometry: Geometry::Axisymmetric,
                ..QUARTIC
            },
        )
        .unwrap();
        let n = pts.len() / 2;
        let c = [0.4, -0.8, 1.3, 0.6, -0.5, 1.9, -0.7, 1.1, -1.6];
        let (f, lap): (Vec<f64>, Vec<f64>) = (0..n)
            .map(|i| even_in_r(&c, pts[2 * i], pts[2 * i + 1]))
            .unzip();
        // the axis side is mirrored: only r and z away from the free edges
        let (lo, hi) = (-0.1 * dx + 2.0 * h, 1.0 + 0.1 * dx - 2.0 * h);
        let inside = |i: &usize| pts[2 * i] <= hi && (lo..=hi).contains(&pts[2 * i + 1]);
        let on_axis = (0..n).filter(|i| inside(i) && pts[2 * i] == 0.0).count();
        assert!(on_axis > 5, "{name}");
        let e = worst(&ops, &f, &lap, (0..n).filter(inside));
        assert!(e < 1e-9, "{name}: {e:e}");
    }
}

#[test]
fn fourth_order_on_a_lattice() {
    // f = sin(x) cos(2 y) (Laplacian -5 f) on the interior of lattices:
    // the error falls as dx^4 (the fifth-order term cancels by symmetry)
    let err = |side: usize| {
        let dx = 1.0 / (side - 1) as f64;
        let pts = lattice(side, dx);
        let h = 1.6 * dx;
        let ops = Stencils::build(&pts, 2, &[h], None, QUARTIC).unwrap();
        let n = pts.len() / 2;
        let f: Vec<f64> = (0..n)
            .map(|i| pts[2 * i].sin() * (2.0 * pts[2 * i + 1]).cos())
            .collect();
        let lap: Vec<f64> = f.iter().map(|v| -5.0 * v).collect();
        let (lo, hi) = (0.25, 0.75); // the same region at every resolution
        let inside =
            |i: &usize| (lo..=hi).contains(&pts[2 * i]) && (lo..=hi).contains(&pts[2 * i + 1]);
        let got = ops.laplacian(&f).unwrap();
        (0..n)
            .filter(inside)
            .map(|i| (got[i] - lap[i]).abs())
            .fold(0.0, f64::max)
    };
    let (coarse, fine) = (err(21), err(41));
    let order = (coarse / fine).log2();
    assert!(
        order > 3.7,
        "observed order {order:.2} ({coarse:e} -> {fine:e})"
    );
}
