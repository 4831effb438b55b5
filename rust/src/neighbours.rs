//! Neighbour search on a uniform cell list, parallel with rayon, producing a
//! compact (CSR) list.
//!
//! Gather convention with a per-particle radius: j is a neighbour of i when
//! `|x_j - x_i| <= radius_i` (for MSPH, `radius_i = 2 h_i`), and i is always
//! its own neighbour. The relation is not symmetric when h varies.
//!
//! Each particle scans the cells that the box from `x_i - radius_i` to
//! `x_i + radius_i` overlaps. The cell table is a dense array when the
//! cloud's bounding box holds at most a few cells per particle, with cells of
//! half the largest radius (in 2D a block of 5 x 5 cells, 2.5 radii wide,
//! instead of 3 x 3 cells of one radius, 3 wide: ~30% fewer candidates), and
//! otherwise a hash map with cells of the largest radius (clustered clouds
//! with outliers), so memory stays O(N).
//! The order of each particle's neighbours is fixed (cell by cell, then by
//! index), so the list is identical for any number of threads;
//! [`NeighbourList::sort_rows`] puts each row in index order.

use std::collections::HashMap;

use rayon::prelude::*;

use crate::cloud::{collect_indexed, PARALLEL_MIN};
use crate::error::{CoreError, Result};

/// Particles per parallel work item.
const CHUNK: usize = 2048;

/// Chunks per wave of the search (at least four per thread): 32 chunks'
/// output is ~6 MB, reused from wave to wave.
const WAVE: usize = 32;

/// A CSR neighbour list: the neighbours of i are `indices[offsets[i]..offsets[i + 1]]`.
/// Invariant (relied on by [`crate::sparse`]): every index is < `len()`, and
/// offsets rise from 0 to `nnz()`. Only the builders here create lists.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NeighbourList {
    offsets: Vec<usize>,
    indices: Vec<u32>,
}

impl NeighbourList {
    /// Row offsets (length N + 1).
    pub fn offsets(&self) -> &[usize] {
        &self.offsets
    }

    /// Neighbour indices, row after row.
    pub fn indices(&self) -> &[u32] {
        &self.indices
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    /// True when there are no particles.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Total number of (i, j) pairs.
    pub fn nnz(&self) -> usize {
        self.indices.len()
    }

    /// Neighbours of particle i (i included).
    pub fn of(&self, i: usize) -> &[u32] {
        &self.indices[self.offsets[i]..self.offsets[i + 1]]
    }

    /// Number of neighbours of i (i included).
    pub fn count(&self, i: usize) -> usize {
        self.offsets[i + 1] - self.offsets[i]
    }

    /// Bytes held by the list.
    pub fn memory_bytes(&self) -> usize {
        self.offsets.len() * std::mem::size_of::<usize>() + self.indices.len() * 4
    }

    /// Sort each row's neighbours by index, moving `data` (one value per
    /// pair, e.g. a stencil's weights) along with them: rows that are
    /// translates of one another (a lattice's interior) then list their
    /// neighbours at the same offsets, which the explicit heat kernel
    /// vectorises across rows ([`crate::heat`]). Rows in parallel blocks
    /// ([`crate::sparse::for_each_row_pair`]), each sorted alone (an
    /// insertion sort: rows are short and come in sorted runs, one per
    /// cell), so the result is the same for any thread count. Panics if
    /// `data` is not one value per pair.
    pub fn sort_rows(&mut self, data: &mut [f64]) {
        assert_eq!(
            data.len(),
            self.indices.len(),
            "one value per neighbour pair"
        );
        crate::sparse::for_each_row_pair(&self.offsets, &mut self.indices, data, |_, idx, val| {
            insertion_sort(idx, val)
        });
    }

    /// The reference O(N^2) search, for tests.
    pub fn brute_force<const D: usize>(points: &[[f64; D]], radius: &[f64]) -> Self {
        let mut offsets = vec![0];
        let mut indices = Vec::new();
        for (i, p) in points.iter().enumerate() {
            let r2 = radius[i] * radius[i];
            indices.extend(
                (0..points.len())
                    .filter(|&j| dist2(p, &points[j]) <= r2 || j == i)
                    .map(|j| j as u32),
            );
            offsets.push(indices.len());
        }
        Self { offsets, indices }
    }

    /// Cell-list search. `points` and `radius` must be finite, radius > 0
    /// (checked by the caller, see [`crate::cloud`]).
    pub fn build<const D: usize>(points: &[[f64; D]], radius: &[f64]) -> Result<Self> {
        Self::build_with(points, radius, CellTable::Auto)
    }

    /// Cell-list search with the cell table chosen explicitly (for tests).
    pub fn build_with<const D: usize>(
        points: &[[f64; D]],
        radius: &[f64],
        table: CellTable,
    ) -> Result<Self> {
        let n = points.len();
        if n == 0 {
            return Ok(Self {
                offsets: vec![0],
                indices: Vec::new(),
            });
        }
        if n >= u32::MAX as usize {
            return Err(CoreError::input(
                "points",
                format!("{n} particles exceed the limit of {}", u32::MAX - 1),
            ));
        }
        let grid = Grid::new(points, radius, table)?;
        let wave = WAVE.max(4 * rayon::current_num_threads());
        Ok(Self::gather_in_waves(points, radius, &grid, CHUNK, wave))
    }

    /// Gather every particle's neighbours, `wave` chunks of `chunk` particles
    /// at a time: the chunks of a wave are scanned in parallel into buffers
    /// reused from wave to wave (a few MB, in cache), then copied in parallel
    /// to their place in the list, which the wave's counts fix. The scan's
    /// output is not held for the whole cloud: a 2D MSPH build touches ~345 B
    /// of fresh memory per particle instead of ~435 (each page a fault that
    /// the kernel clears: a quarter of a build's CPU time).
    fn gather_in_waves<const D: usize>(
        points: &[[f64; D]],
        radius: &[f64],
        grid: &Grid<D>,
        chunk: usize,
        wave: usize,
    ) -> Self {
        let n = points.len();
        let nchunks = n.div_ceil(chunk);
        let mut offsets = vec![0usize; n + 1];
        let mut indices: Vec<u32> = Vec::new();
        // (counts, indices) per chunk of a wave, their capacity kept
        let mut bufs: Vec<(Vec<u32>, Vec<u32>)> = (0..wave.min(nchunks))
            .map(|_| (Vec::with_capacity(chunk), Vec::with_capacity(chunk * 24)))
            .collect();
        let scan = |c: usize, (counts, idx): &mut (Vec<u32>, Vec<u32>)| {
            counts.clear();
            idx.clear();
            for i in c * chunk..((c + 1) * chunk).min(n) {
                let before = idx.len();
                grid.gather(points, i, radius[i], idx);
                counts.push((idx.len() - before) as u32);
            }
        };
        let mut first_chunk = 0;
        while first_chunk < nchunks {
            let here = wave.min(nchunks - first_chunk);
            let bufs = &mut bufs[..here];
            bufs.par_iter_mut()
                .enumerate()
                .for_each(|(k, b)| scan(first_chunk + k, b));
            let start = indices.len();
            let added: usize = bufs.iter().map(|b| b.1.len()).sum();
            if indices.capacity() - start < added {
                // room for the particles left at the mean count so far, with a
                // margin; a large list grows in place (realloc remaps its pages)
                let done = (first_chunk + here) * chunk;
                let guess = (start + added) / done.min(n) * n.saturating_sub(done) * 9 / 8;
                indices.reserve(added + guess);
            }
            // each chunk's destination: its slots in `indices`, its rows'
            // offsets (past its first row) and the running sum before it
            let (mut spare, mut rows) = (
                &mut indices.spare_capacity_mut()[..added],
                &mut offsets[first_chunk * chunk + 1..],
            );
            let mut dests = Vec::with_capacity(here);
            let mut end = start;
            for (counts, idx) in bufs.iter() {
                let (dst, tail) = spare.split_at_mut(idx.len());
                let (row, rest) = rows.split_at_mut(counts.len());
                dests.push((dst, row, end));
                (spare, rows, end) = (tail, rest, end + idx.len());
            }
            let place = |((counts, idx), (dst, row, first)): Placed<'_>| {
                crate::pages::populate(dst);
                crate::pages::populate(row);
                for (d, &j) in dst.iter_mut().zip(idx) {
                    d.write(j);
                }
                let mut end = first;
                for (o, &c) in row.iter_mut().zip(counts) {
                    end += c as usize;
                    *o = end;
                }
            };
            bufs.par_iter().zip(dests).for_each(place);
            // SAFETY: the `added` slots after `start` were all written just above
            unsafe { indices.set_len(start + added) };
            first_chunk += here;
        }
        indices.shrink_to_fit();
        Self { offsets, indices }
    }
}

/// Sort `idx` ascending, applying the same moves to `val` (the indices of
/// a row are distinct, so the order is unique).
fn insertion_sort(idx: &mut [u32], val: &mut [f64]) {
    for k in 1..idx.len() {
        let (j, v) = (idx[k], val[k]);
        let mut m = k;
        while m > 0 && idx[m - 1] > j {
            idx[m] = idx[m - 1];
            val[m] = val[m - 1];
            m -= 1;
        }
        idx[m] = j;
        val[m] = v;
    }
}

/// Stable counting sort of `keys` (each below `nc`): where each key's run
/// starts (`nc + 1` entries, the last `keys.len()`) and the indices of `keys`
/// sorted by key, by index within a key. `blocks` contiguous blocks of keys
/// are counted and scattered in parallel (at 1e7 particles the serial sort
/// took ~0.05 s of a 2.7 s two-thread build); a stable sort's order is
/// unique, so the result is the same for any number of blocks.
fn counting_sort(keys: &[u32], nc: usize, blocks: usize) -> (Vec<u32>, Vec<u32>) {
    let n = keys.len();
    let blocks = blocks.max(1);
    let size = n.div_ceil(blocks).max(1);
    // `f(b, block b's counts per cell, block b's keys)` for every block: on
    // this thread for one block (no hand-off to a pool), else in parallel
    let each_block = |next: &mut [u32], f: &BlockFn<'_>| {
        if blocks == 1 {
            f(0, next, keys);
        } else {
            next.par_chunks_mut(nc)
                .zip(keys.par_chunks(size))
                .enumerate()
                .for_each(|(b, (next, ks))| f(b, next, ks));
        }
    };
    // per block, how many of its keys fall in each cell
    let mut next = vec![0u32; blocks * nc];
    each_block(&mut next, &|_, count, ks| {
        for &k in ks {
            count[k as usize] += 1;
        }
    });
    // then each (cell, block)'s first slot: cells in order, blocks in order
    // within a cell (so indices stay in order within a cell)
    let mut start = vec![0u32; nc + 1];
    let mut run = 0u32;
    for (c, s) in start.iter_mut().enumerate().take(nc) {
        *s = run;
        for b in 0..blocks {
            let slot = &mut next[b * nc + c];
            (*slot, run) = (run, run + *slot);
        }
    }
    start[nc] = run;
    let mut sorted = vec![0u32; n];
    let out = Slots(sorted.as_mut_ptr());
    each_block(&mut next, &|b, next, ks| {
        for (j, &k) in ks.iter().enumerate() {
            let slot = &mut next[k as usize];
            // SAFETY: every (cell, block) owns the slots from its first
            // one to the next (cell, block)'s, disjoint and all below n,
            // and `sorted` outlives this loop
            unsafe { out.write(*slot as usize, (b * size + j) as u32) };
            *slot += 1;
        }
    });
    (start, sorted)
}

/// A block's work in [`counting_sort`]: (block, its counts per cell, its keys).
type BlockFn<'a> = dyn Fn(usize, &mut [u32], &[u32]) + Sync + 'a;

/// `sorted`'s buffer, written by several threads at disjoint slots.
struct Slots(*mut u32);

// SAFETY: the threads write disjoint slots (see `counting_sort`)
unsafe impl Sync for Slots {}

impl Slots {
    /// # Safety
    /// `i` is in bounds and no other thread writes slot `i`.
    unsafe fn write(&self, i: usize, v: u32) {
        unsafe { self.0.add(i).write(v) }
    }
}

/// A chunk's (counts, indices) and where they go: its slots in the list,
/// its rows' end offsets, the list's length before it.
type Placed<'a> = (
    &'a (Vec<u32>, Vec<u32>),
    (&'a mut [std::mem::MaybeUninit<u32>], &'a mut [usize], usize),
);

/// How cells are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellTable {
    /// Dense when the bounding box holds at most 4 N + 1024 cells, hashed otherwise.
    Auto,
    /// Dense whenever the table has at most 2^26 cells.
    Dense,
    Hashed,
}

#[inline]
fn dist2<const D: usize>(a: &[f64; D], b: &[f64; D]) -> f64 {
    let mut s = 0.0;
    for k in 0..D {
        let d = a[k] - b[k];
        s += d * d;
    }
    s
}

/// Cells per largest radius of a dense table (see [`Grid::new`]).
const FINE: usize = 2;

/// Particles sorted by cell, with either a dense or a hashed cell table.
struct Grid<const D: usize> {
    lo: [f64; D],
    /// cell side: the largest radius, or half of it (a dense table, see [`Grid::new`])
    cell: f64,
    dims: [usize; D],
    /// particle indices sorted by cell (stable: by index within a cell)
    sorted: Vec<u32>,
    /// their positions, in the same order (the scan reads them in sequence)
    sorted_points: Vec<[f64; D]>,
    cells: Cells<D>,
}

enum Cells<const D: usize> {
    /// start of each linear cell in `sorted`, length ncells + 1
    Dense(Vec<u32>),
    /// (start, end) in `sorted` per occupied cell
    Hashed(HashMap<[usize; D], (u32, u32)>),
}

impl<const D: usize> Grid<D> {
    fn new(points: &[[f64; D]], radius: &[f64], table: CellTable) -> Result<Self> {
        let n = points.len();
        // maxima and minima are exact in any order: the same grid for any thread count
        let cell = if n < PARALLEL_MIN {
            radius.iter().cloned().fold(0.0, f64::max)
        } else {
            radius.par_iter().cloned().reduce(|| 0.0, f64::max)
        };
        let empty = ([f64::INFINITY; D], [f64::NEG_INFINITY; D]);
        // the bounding box of two boxes (a point is the box from it to itself)
        let merge = |(mut lo, mut hi): ([f64; D], [f64; D]), (blo, bhi): ([f64; D], [f64; D])| {
            for k in 0..D {
                lo[k] = lo[k].min(blo[k]);
                hi[k] = hi[k].max(bhi[k]);
            }
            (lo, hi)
        };
        let (lo, hi) = if n < PARALLEL_MIN {
            points.iter().map(|p| (*p, *p)).fold(empty, merge)
        } else {
            points.par_iter().map(|p| (*p, *p)).reduce(|| empty, merge)
        };
        let largest = cell;
        for k in 0..D {
            let span = (hi[k] - lo[k]) / largest;
            if !(span < 1e15) {
                return Err(CoreError::input(
                    "points",
                    format!(
                        "the cloud spans {:e} along axis {k} but the largest kernel support is {largest:e}; \
                         a ratio above 1e15 cannot be resolved in double precision (rescale the problem)",
                        hi[k] - lo[k]
                    ),
                ));
            }
        }
        // cells per axis and in all for cells of side `largest / reach`
        let shape = |reach: usize| {
            let mut dims = [1usize; D];
            let mut ncells = 1.0f64;
            for k in 0..D {
                dims[k] = ((hi[k] - lo[k]) / (largest / reach as f64)) as usize + 1;
                ncells *= dims[k] as f64;
            }
            (dims, ncells)
        };
        let fits = |ncells: f64| match table {
            // forced dense still refuses a table too large to allocate
            CellTable::Dense => ncells <= (1u64 << 26) as f64,
            CellTable::Hashed => false,
            CellTable::Auto => ncells <= (4 * n + 1024) as f64,
        };
        // a dense table takes cells of half the largest support where they
        // fit: a particle then scans 5^D cells, a (2.5 r)^D block, instead
        // of 3^D cells of side r, a (3 r)^D block (in 2D 30% fewer
        // candidates; each row of cells is still one range of `sorted`)
        let (reach, (dims, ncells), dense) = match shape(FINE) {
            fine if fits(fine.1) => (FINE, fine, true),
            _ => {
                let coarse = shape(1);
                (1, coarse, fits(coarse.1))
            }
        };
        let cell = largest / reach as f64;
        let mut grid = Grid {
            lo,
            cell,
            dims,
            sorted: Vec::new(),
            sorted_points: Vec::new(),
            cells: Cells::Dense(Vec::new()),
        };
        let coord =
            |p: &[f64; D]| -> [usize; D] { std::array::from_fn(|k| grid.axis_cell(k, p[k])) };
        if dense {
            let nc = ncells as usize;
            let keys: Vec<u32> = collect_indexed(n, |i| grid.linear(&coord(&points[i])) as u32);
            // a block per thread, each with a count per cell: at most 8, and
            // no more counts than particles (4 B each; a sparse cloud's dense
            // table has up to 4 N + 1024 cells)
            let blocks = if n < PARALLEL_MIN {
                1
            } else {
                rayon::current_num_threads().min(8).min(n / nc).max(1)
            };
            let (start, sorted) = counting_sort(&keys, nc, blocks);
            grid.sorted = sorted;
            grid.cells = Cells::Dense(start);
        } else {
            let mut keyed: Vec<([usize; D], u32)> = points
                .iter()
                .enumerate()
                .map(|(i, p)| (coord(p), i as u32))
                .collect();
            keyed.sort_unstable();
            let mut map = HashMap::new();
            let mut s = 0;
            while s < n {
                let mut e = s;
                while e < n && keyed[e].0 == keyed[s].0 {
                    e += 1;
                }
                map.insert(keyed[s].0, (s as u32, e as u32));
                s = e;
            }
            grid.sorted = keyed.into_iter().map(|k| k.1).collect();
            grid.cells = Cells::Hashed(map);
        }
        let sorted = &grid.sorted;
        grid.sorted_points = collect_indexed(n, |k| points[sorted[k] as usize]);
        Ok(grid)
    }

    /// The cell index along axis k of coordinate x (clamped to the table;
    /// monotone in x).
    #[inline]
    fn axis_cell(&self, k: usize, x: f64) -> usize {
        (((x - self.lo[k]) / self.cell) as usize).min(self.dims[k] - 1)
    }

    #[inline]
    fn linear(&self, c: &[usize; D]) -> usize {
        let mut l = 0;
        for k in (0..D).rev() {
            l = l * self.dims[k] + c[k];
        }
        l
    }

    #[inline]
    fn cell_range(&self, c: &[usize; D]) -> (usize, usize) {
        match &self.cells {
            Cells::Dense(start) => {
                let l = self.linear(c);
                (start[l] as usize, start[l + 1] as usize)
            }
            Cells::Hashed(map) => map
                .get(c)
                .map_or((0, 0), |&(s, e)| (s as usize, e as usize)),
        }
    }

    /// Append the neighbours of particle i (within `r` of it) to `out`.
    /// With a dense table the cells of a row along the first axis are
    /// consecutive in `sorted`, so each row of the 3^D block is one range.
    fn gather(&self, points: &[[f64; D]], i: usize, r: f64, out: &mut Vec<u32>) {
        let p = &points[i];
        let r2 = r * r;
        // the cells that can hold a point within r of p along each axis:
        // those of p - r and p + r (widened by a relative 1e-12, past the
        // rounding of the distance test) by the map that placed the points,
        // which is monotone, so no neighbour is missed for any spacing or
        // offset (p's own cell +- 1 missed some at exactly r on lattices)
        let margin = r * (1.0 + 1e-12);
        let mut lo = [0usize; D];
        let mut hi = [0usize; D];
        for k in 0..D {
            lo[k] = self.axis_cell(k, p[k] - margin);
            hi[k] = self.axis_cell(k, p[k] + margin);
        }
        let dense = matches!(self.cells, Cells::Dense(_));
        // odometer over the block of cells, first axis fastest (whole rows
        // at once when dense)
        let first = usize::from(dense);
        let mut c = lo;
        loop {
            let (s, e) = if dense {
                let mut end = c;
                end[0] = hi[0];
                (self.cell_range(&c).0, self.cell_range(&end).1)
            } else {
                self.cell_range(&c)
            };
            self.scan(p, i, r2, s, e, out);
            let mut k = first;
            loop {
                if k == D {
                    return;
                }
                if c[k] < hi[k] {
                    c[k] += 1;
                    break;
                }
                c[k] = lo[k];
                k += 1;
            }
        }
    }

    /// Append the particles `sorted[s..e]` within sqrt(r2) of p (and i
    /// itself), in order.
    #[inline]
    fn scan(&self, p: &[f64; D], i: usize, r2: f64, s: usize, e: usize, out: &mut Vec<u32>) {
        // branch-free: every candidate is written, the count advances only
        // for a neighbour (about 40% of candidates on a lattice: a branch
        // per candidate mispredicted often and held back the search)
        let start = out.len();
        out.reserve(e - s);
        let dst = &mut out.spare_capacity_mut()[..e - s];
        let mut k = 0;
        for (&j, q) in self.sorted[s..e].iter().zip(&self.sorted_points[s..e]) {
            dst[k].write(j);
            k += usize::from((dist2(p, q) <= r2) | (j as usize == i));
        }
        // SAFETY: the first k spare slots were written just above
        unsafe { out.set_len(start + k) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sorted_rows(list: &NeighbourList) -> Vec<Vec<u32>> {
        (0..list.len())
            .map(|i| {
                let mut v = list.of(i).to_vec();
                v.sort_unstable();
                v
            })
            .collect()
    }

    /// Waves of a few tiny chunks (many waves, ragged last chunk and wave,
    /// the list grown past its first guess) give the list of one chunk, in
    /// the same order, and the brute-force neighbour sets.
    #[test]
    fn waves_of_any_size_give_the_same_list() {
        let mut next = crate::testing::uniform(7);
        let n = 1500;
        let pts: Vec<[f64; 2]> = (0..n).map(|_| [next(), next() * next()]).collect();
        // a sparse first wave (small radii), then dense ones: the first guess is short
        let radius: Vec<f64> = (0..n).map(|i| if i < 200 { 0.01 } else { 0.08 }).collect();
        let brute = sorted_rows(&NeighbourList::brute_force(&pts, &radius));
        for table in [CellTable::Dense, CellTable::Hashed] {
            let grid = Grid::new(&pts, &radius, table).unwrap();
            let whole = NeighbourList::gather_in_waves(&pts, &radius, &grid, n, 1);
            assert_eq!(sorted_rows(&whole), brute, "{table:?}");
            for (chunk, wave) in [(7, 3), (1, 1), (64, 2), (2048, 32), (100, 200)] {
                let list = NeighbourList::gather_in_waves(&pts, &radius, &grid, chunk, wave);
                assert_eq!(list, whole, "chunk {chunk}, wave {wave}, {table:?}");
                assert_eq!(list.indices.capacity(), list.indices.len());
            }
        }
    }

    /// The parallel counting sort gives a stable sort by key for any number
    /// of blocks: more blocks than keys, one key only, empty cells, one cell.
    #[test]
    fn counting_sort_is_stable_for_any_block_count() {
        let mut next = crate::testing::uniform(11);
        for (n, nc) in [(1000, 37), (5, 9), (300, 1), (64, 200), (1, 1)] {
            let keys: Vec<u32> = (0..n).map(|_| (next() * nc as f64) as u32).collect();
            let mut order: Vec<u32> = (0..n as u32).collect();
            order.sort_by_key(|&i| keys[i as usize]); // stable
            let mut start = vec![0u32; nc + 1];
            for c in 0..nc {
                start[c + 1] = start[c] + keys.iter().filter(|&&k| k as usize == c).count() as u32;
            }
            for blocks in [1, 2, 3, 7, 8, 2 * n] {
                let got = counting_sort(&keys, nc, blocks);
                assert_eq!(
                    got,
                    (start.clone(), order.clone()),
                    "n {n}, nc {nc}, blocks {blocks}"
                );
            }
        }
    }

    /// Lattices with neighbours at exactly the radius (m spacings; inexact
    /// spacings and offsets), searched on both tables, give the brute-force
    /// sets: the block of cells is that of p - r to p + r. (The old block,
    /// p's own cell +- 1, missed neighbours on 3 of these 180 lattices on
    /// either table: spacing 0.1, 0.3 or 1/3, offset 0.3, radius 3 spacings;
    /// p's cell +- 2 of the finer dense cells on 5.)
    #[test]
    fn neighbours_at_exactly_the_radius_are_found_on_lattices() {
        let side = 25;
        for dx in [0.1, 0.3, 1.0 / 3.0, 0.07, 7e-3, 0.123456789] {
            for off in [0.0, 0.3, -1.7, 12.345, 1e3 / 7.0] {
                for m in [1.0, 2.0, 3.0, 2.4, 5f64.sqrt(), 8f64.sqrt()] {
                    let pts: Vec<[f64; 2]> = (0..side * side)
                        .map(|k| {
                            [
                                off + (k % side) as f64 * dx,
                                0.5 * off + (k / side) as f64 * dx,
                            ]
                        })
                        .collect();
                    let radius = vec![m * dx; pts.len()];
                    let brute = NeighbourList::brute_force(&pts, &radius);
                    for table in [CellTable::Dense, CellTable::Hashed] {
                        let list = NeighbourList::build_with(&pts, &radius, table).unwrap();
                        assert_eq!(
                            sorted_rows(&list),
                            sorted_rows(&brute),
                            "spacing {dx}, offset {off}, radius {m} spacings, {table:?}"
                        );
                    }
                }
            }
        }
    }

    /// Sorted rows hold the same pairs, each row in index order with its
    /// values moved along, for any thread count (below and above the
    /// parallel threshold, ragged last chunk), and an empty list stays empty.
    #[test]
    fn sorted_rows_carry_their_values_for_any_thread_count() {
        let mut next = crate::testing::uniform(5);
        for n in [1500, PARALLEL_MIN + 3 * CHUNK + 17] {
            let pts: Vec<[f64; 2]> = (0..n).map(|_| [next(), next()]).collect();
            let radius = vec![2.5 / (n as f64).sqrt(); n];
            let list = NeighbourList::build(&pts, &radius).unwrap();
            // each pair's value names the pair
            let tag = |i: usize, j: u32| (i * n) as f64 + j as f64;
            let values: Vec<f64> = (0..n)
                .flat_map(|i| list.of(i).iter().map(move |&j| tag(i, j)))
                .collect();
            let want = sorted_rows(&list);
            assert!(want.iter().zip(0..n).any(|(r, i)| r != list.of(i)));
            for threads in 1..=3 {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let (mut sorted, mut data) = (list.clone(), values.clone());
                pool.install(|| sorted.sort_rows(&mut data));
                assert_eq!(sorted.offsets, list.offsets);
                for (i, row) in want.iter().enumerate() {
                    assert_eq!(sorted.of(i), &row[..], "n {n}, row {i}");
                    let (a, b) = (sorted.offsets[i], sorted.offsets[i + 1]);
                    let tags: Vec<f64> = row.iter().map(|&j| tag(i, j)).collect();
                    assert_eq!(data[a..b], tags[..], "n {n}, row {i}");
                }
            }
        }
        let mut empty = NeighbourList::brute_force::<2>(&[], &[]);
        empty.sort_rows(&mut []);
        assert!(empty.is_empty() && empty.nnz() == 0);
    }
}
