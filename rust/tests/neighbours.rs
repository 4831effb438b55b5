//! The cell list against brute force.

use shsph::neighbours::{CellTable, NeighbourList};

use crate::common::{clustered, jittered, lattice, random};

fn to_points<const D: usize>(flat: &[f64]) -> Vec<[f64; D]> {
    flat.chunks_exact(D)
        .map(|c| {
            let mut p = [0.0; D];
            p.copy_from_slice(c);
            p
        })
        .collect()
}

fn sorted_sets(list: &NeighbourList) -> Vec<Vec<u32>> {
    (0..list.len())
        .map(|i| {
            let mut v = list.of(i).to_vec();
            v.sort_unstable();
            v
        })
        .collect()
}

fn check<const D: usize>(flat: &[f64], radius: &[f64]) {
    let pts = to_points::<D>(flat);
    let brute = NeighbourList::brute_force(&pts, radius);
    for table in [CellTable::Auto, CellTable::Dense, CellTable::Hashed] {
        let fast = NeighbourList::build_with(&pts, radius, table).unwrap();
        assert_eq!(sorted_sets(&fast), sorted_sets(&brute), "{table:?}");
        for i in 0..fast.len() {
            assert!(fast.of(i).contains(&(i as u32)), "i is its own neighbour");
        }
    }
}

#[test]
fn random_clouds_with_variable_h() {
    let n = 1500;
    let flat = random(n, 2, 1.0, 7);
    let radius: Vec<f64> = (0..n)
        .map(|i| 0.02 + 0.06 * ((i * 37) % 11) as f64 / 10.0)
        .collect();
    check::<2>(&flat, &radius);
    let flat1 = random(400, 1, 1.0, 8);
    check::<1>(&flat1, &vec![0.013; 400]);
    let flat3 = random(800, 3, 1.0, 9);
    let r3: Vec<f64> = (0..800)
        .map(|i| 0.08 + 0.1 * (i % 5) as f64 / 4.0)
        .collect();
    check::<3>(&flat3, &r3);
}

#[test]
fn clustered_cloud_with_outliers() {
    let flat = clustered(3000, 3);
    let n = flat.len() / 2;
    let radius: Vec<f64> = (0..n)
        .map(|i| if i % 2 == 0 { 0.05 } else { 0.11 })
        .collect();
    check::<2>(&flat, &radius);
}

#[test]
fn lattice_with_points_on_the_support_edge() {
    // radius exactly 2 dx: lattice points at distance 2 dx are neighbours (<=)
    let flat = lattice(30, 0.1);
    check::<2>(&flat, &vec![0.2; 900]);
    let pts = to_points::<2>(&flat);
    let list = NeighbourList::build(&pts, &vec![0.2; 900]).unwrap();
    // an interior point: 13 lattice points within 2 dx (if rounding keeps 0.2 exact)
    assert!(list.count(15 * 30 + 15) >= 9);
    check::<2>(&jittered(25, 0.1, 0.3, 1), &vec![0.15; 625]);
}

#[test]
fn duplicated_points_are_mutual_neighbours() {
    let flat = vec![0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 2.0, 2.0];
    check::<2>(&flat, &[1e-9, 1e-9, 1e-9, 1e-9]);
    let pts = to_points::<2>(&flat);
    let list = NeighbourList::build(&pts, &[1e-9; 4]).unwrap();
    assert_eq!(list.count(0), 3);
    assert_eq!(list.count(3), 1);
}

#[test]
fn same_list_for_any_thread_count() {
    let flat = random(20_000, 2, 1.0, 11);
    let pts = to_points::<2>(&flat);
    let radius = vec![0.02; 20_000];
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let a = one.install(|| NeighbourList::build(&pts, &radius).unwrap());
    let b = two.install(|| NeighbourList::build(&pts, &radius).unwrap());
    assert_eq!(a, b);
}

/// A cloud large enough for the grid's parallel passes (bounding box, sorted
/// positions, row offsets): every sampled row equals brute force, the offsets
/// run over every entry, and the list is the same on 1 and 3 threads, with
/// both cell tables.
#[test]
fn large_cloud_rows_match_brute_force_on_any_thread_count() {
    let n = 60_000;
    let flat = random(n, 2, 1.0, 23);
    let pts = to_points::<2>(&flat);
    let radius: Vec<f64> = (0..n)
        .map(|i| 0.006 + 0.004 * ((i % 7) as f64 / 7.0))
        .collect();
    let pool = |t| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .unwrap()
    };
    for table in [CellTable::Dense, CellTable::Hashed] {
        let one = pool(1).install(|| NeighbourList::build_with(&pts, &radius, table).unwrap());
        let three = pool(3).install(|| NeighbourList::build_with(&pts, &radius, table).unwrap());
        assert_eq!(one, three, "{table:?}");
        assert_eq!(one.offsets()[n], one.nnz());
        for i in (0..n).step_by(397) {
            let r2 = radius[i] * radius[i];
            let want: Vec<u32> = (0..n)
                .filter(|&j| {
                    let (dx, dy) = (pts[i][0] - pts[j][0], pts[i][1] - pts[j][1]);
                    dx * dx + dy * dy <= r2 || j == i
                })
                .map(|j| j as u32)
                .collect();
            let mut got = one.of(i).to_vec();
            got.sort_unstable();
            assert_eq!(got, want, "row {i}, {table:?}");
        }
    }
}

#[test]
fn unresolvable_span_is_an_error() {
    let pts = vec![[0.0, 0.0], [1e300, 0.0]];
    assert!(NeighbourList::build(&pts, &[1e-300, 1e-300]).is_err());
}
