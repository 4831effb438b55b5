//! Groups of four consecutive rows that share one stencil shape, for the
//! multi-step explicit kernel.
//!
//! On a lattice (and on any cloud where a run of rows has the same
//! neighbour offsets) the k-th neighbour of row `4g + l` is the k-th
//! neighbour of row `4g` plus `l`. The four rows' k-th values are then four
//! consecutive values of the field, which one vector load reads, where the
//! row-by-row kernel gathers each row's neighbours one by one (a gather costs
//! several times a load and was most of the kernel's time). The weights of
//! such a group are stored neighbour-major (the four rows' k-th weights
//! side by side), so they too are one load. A lane of the vector then does a
//! row's additions in the row kernel's order: the same bits.
//!
//! The packed groups cost 9 bytes per stencil entry of a shared group (the
//! weights, and one row's indices per four rows) and are built once, on a
//! solver's first multi-step pass; the kernel reads them instead of the CSR
//! for those rows, 25% fewer bytes than the CSR's 12 per entry.

use rayon::prelude::*;

/// Rows per group: the lanes of the kernel's vectors.
pub(super) const GROUP: usize = 4;

/// Rows per parallel block of the build (a multiple of [`GROUP`]).
const BLOCK: usize = 1024 * GROUP;

/// The shared groups of a CSR pattern: their shape and neighbour-major
/// weights, packed (the kernel reads these instead of the CSR).
#[derive(Clone)]
pub(super) struct Groups {
    /// per group g of rows `4g..4g + 4` (a trailing partial group has none),
    /// and one more: group g's entries are `start[g]..start[g + 1]` of
    /// `first`, four times that of `weights`; none when the group is not
    /// shared (its rows are not all free, of one count c >= 1, with row
    /// `4g + l`'s k-th neighbour row `4g`'s k-th plus l, for all k)
    start: Vec<usize>,
    /// row 4g's neighbours, per shared group
    pub(super) first: Vec<u32>,
    /// per shared group, its rows' weights neighbour-major: entry `4k + l`
    /// of its run is row `4g + l`'s k-th weight
    pub(super) weights: Vec<f64>,
}

/// True when rows `r..r + 4` form a shared group (see [`Groups::start`]).
fn shares(offsets: &[usize], indices: &[u32], fixed: &[bool], r: usize) -> bool {
    if fixed[r..r + GROUP].iter().any(|&f| f) {
        return false;
    }
    let s = offsets[r];
    let c = offsets[r + 1] - s;
    let first = &indices[s..s + c];
    c > 0
        && (1..GROUP).all(|l| {
            let (a, b) = (offsets[r + l], offsets[r + l + 1]);
            b - a == c
                && indices[a..b]
                    .iter()
                    .zip(first)
                    .all(|(&j, &j0)| j as usize == j0 as usize + l)
        })
}

impl Groups {
    /// The groups of the pattern `offsets`/`indices` (a CSR with `fixed.len()`
    /// rows) and its weights `w`: which groups are shared, in parallel blocks
    /// of rows, then their entries packed, in parallel blocks again.
    pub(super) fn build(offsets: &[usize], indices: &[u32], w: &[f64], fixed: &[bool]) -> Self {
        let n = fixed.len();
        debug_assert!(offsets.len() == n + 1 && offsets[n] == w.len() && indices.len() == w.len());
        let groups = n / GROUP;
        let blocks = groups.div_ceil(BLOCK / GROUP);
        let of_block = |b: usize| (b * BLOCK / GROUP)..((b + 1) * BLOCK / GROUP).min(groups);
        // each group's count (0: not shared)
        let counts: Vec<Vec<usize>> = (0..blocks)
            .into_par_iter()
            .map(|b| {
                of_block(b)
                    .map(|g| {
                        let r = GROUP * g;
                        if shares(offsets, indices, fixed, r) {
                            offsets[r + 1] - offsets[r]
                        } else {
                            0
                        }
                    })
                    .collect()
            })
            .collect();
        let mut start = Vec::with_capacity(groups + 1);
        start.push(0);
        let mut total = 0;
        for c in counts.iter().flatten() {
            total += c;
            start.push(total);
        }
        let mut first = vec![0u32; total];
        let mut weights = vec![0.0; GROUP * total];
        let bounds: Vec<usize> = (0..=blocks)
            .map(|b| start[(b * BLOCK / GROUP).min(groups)])
            .collect();
        let firsts = crate::sparse::split_by(&mut first, &bounds, 1);
        let packed = crate::sparse::split_by(&mut weights, &bounds, GROUP);
        firsts
            .into_par_iter()
            .zip(packed)
            .enumerate()
            .for_each(|(b, (idx, wt))| {
                let base = start[of_block(b).start];
                for g in of_block(b) {
                    let (a, e) = (start[g] - base, start[g + 1] - base);
                    let (r, c) = (GROUP * g, e - a);
                    if c == 0 {
                        continue;
                    }
                    let s = offsets[r];
                    idx[a..e].copy_from_slice(&indices[s..s + c]);
                    for l in 0..GROUP {
                        for k in 0..c {
                            wt[GROUP * (a + k) + l] = w[s + l * c + k];
                        }
                    }
                }
            });
        Groups {
            start,
            first,
            weights,
        }
    }

    /// Group g's entries in [`Self::first`] (empty when it is not shared).
    #[inline(always)]
    pub(super) fn entries(&self, g: usize) -> std::ops::Range<usize> {
        self.start[g]..self.start[g + 1]
    }

    /// Number of groups (a cloud of n rows has n / 4).
    pub(super) fn len(&self) -> usize {
        self.start.len() - 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_groups_hold_their_weights_neighbour_major_and_the_rest_as_they_are() {
        // rows 0..4 share the offsets {-1, 0, +2}; rows 4..8 too but row 6 is
        // fixed; rows 8..12 differ in row 9's last offset; rows 12..14 are a
        // trailing partial group
        let shape = |i: usize, last: usize| vec![i + 20 - 1, i + 20, i + 20 + last];
        let mut rows: Vec<Vec<usize>> = (0..14).map(|i| shape(i, 2)).collect();
        rows[9] = shape(9, 3);
        let mut offsets = vec![0];
        let mut indices = vec![];
        for r in &rows {
            indices.extend(r.iter().map(|&j| j as u32));
            offsets.push(indices.len());
        }
        let w: Vec<f64> = (0..indices.len()).map(|k| k as f64).collect();
        let mut fixed = vec![false; 14];
        fixed[6] = true;
        let g = Groups::build(&offsets, &indices, &w, &fixed);
        assert_eq!(g.len(), 3);
        let shared: Vec<bool> = (0..3).map(|k| !g.entries(k).is_empty()).collect();
        assert_eq!(shared, vec![true, false, false]);
        assert_eq!(g.first, vec![19, 20, 22]);
        // group 0: entry 4k + l is row l's weight k, i.e. w[3 l + k]
        for k in 0..3 {
            for l in 0..4 {
                assert_eq!(g.weights[4 * k + l], w[3 * l + k]);
            }
        }
        assert_eq!(g.weights.len(), 12);
        // the same on blocks of every thread count, and an empty pattern
        for threads in 1..=3 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let again = pool.install(|| Groups::build(&offsets, &indices, &w, &fixed));
            assert_eq!(
                (again.start, again.first, again.weights),
                (g.start.clone(), g.first.clone(), g.weights.clone())
            );
        }
        let empty = Groups::build(&[0], &[], &[], &[]);
        assert!(empty.len() == 0 && empty.first.is_empty() && empty.weights.is_empty());
    }
}
