//! Parallel CSR mat-vec over a [`NeighbourList`]'s sparsity pattern.
//!
//! Each row is summed by one thread in neighbour order, so results are
//! bit-for-bit identical for any number of threads.

use rayon::prelude::*;

use crate::neighbours::NeighbourList;

/// Rows per parallel work item.
const ROWS: usize = 4096;

/// `out_i = sum_j w_ij f_j` over the pattern of `nbrs`.
///
/// Panics if `f` or `out` is shorter than the list (callers check lengths and
/// report an input error first).
pub fn apply(nbrs: &NeighbourList, weights: &[f64], f: &[f64], out: &mut [f64]) {
    let n = nbrs.len();
    assert!(f.len() >= n && out.len() >= n && weights.len() == nbrs.nnz());
    let offsets = nbrs.offsets();
    let indices = nbrs.indices();
    let rows = |c: usize, chunk: &mut [f64]| {
        let first = c * ROWS;
        let mut s = offsets[first];
        for (o, &e) in chunk.iter_mut().zip(&offsets[first + 1..]) {
            *o = row_dot(&indices[s..e], &weights[s..e], f);
            s = e;
        }
    };
    if n <= ROWS {
        // small systems (a time step of a few particles): no thread hand-off
        rows(0, &mut out[..n]);
    } else {
        out[..n]
            .par_chunks_mut(ROWS)
            .enumerate()
            .for_each(|(c, chunk)| rows(c, chunk));
    }
}

/// One row's dot product, with four independent accumulators combined in a
/// fixed order (deterministic, and not bound by one add's latency).
#[inline(always)]
fn row_dot(idx: &[u32], w: &[f64], f: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let mut ic = idx.chunks_exact(4);
    let mut wc = w.chunks_exact(4);
    for (i4, w4) in (&mut ic).zip(&mut wc) {
        for k in 0..4 {
            // SAFETY: a NeighbourList only holds indices < its length, and
            // `apply` checked f.len() >= that length.
            acc[k] += w4[k] * unsafe { *f.get_unchecked(i4[k] as usize) };
        }
    }
    let mut tail = 0.0;
    for (&j, &wj) in ic.remainder().iter().zip(wc.remainder()) {
        // SAFETY: as above
        tail += wj * unsafe { *f.get_unchecked(j as usize) };
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// `m` stencils at once: `out[i * m + k] = sum_j w[(nnz_j) * m + k] f_j`.
pub fn apply_blocked(nbrs: &NeighbourList, weights: &[f64], m: usize, f: &[f64], out: &mut [f64]) {
    let (offsets, indices) = (nbrs.offsets(), nbrs.indices());
    let rows = |c: usize, chunk: &mut [f64]| {
        let first = c * ROWS;
        for (k, o) in chunk.chunks_exact_mut(m).enumerate() {
            let i = first + k;
            o.fill(0.0);
            for n in offsets[i]..offsets[i + 1] {
                let fj = f[indices[n] as usize];
                for (ok, wk) in o.iter_mut().zip(&weights[n * m..(n + 1) * m]) {
                    *ok += wk * fj;
                }
            }
        }
    };
    let len = nbrs.len() * m;
    if nbrs.len() <= ROWS {
        rows(0, &mut out[..len]);
    } else {
        out[..len]
            .par_chunks_mut(ROWS * m)
            .enumerate()
            .for_each(|(c, chunk)| rows(c, chunk));
    }
}

/// Entries per parallel block of the vector operations: fixed, so a dot
/// product (block sums added in block order) is the same for any thread count.
pub const BLOCK: usize = 1 << 14;

/// `sum_i a_i b_i`: blocks of [`BLOCK`] summed in parallel, then added in
/// block order (one block, no thread hand-off, for short vectors); each
/// block by [`dot_serial`]: a fixed order, so the same bits for any thread
/// count.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    if a.len() <= BLOCK {
        return dot_serial(a, b);
    }
    a.par_chunks(BLOCK)
        .zip(b.par_chunks(BLOCK))
        .map(|(x, y)| dot_serial(x, y))
        .collect::<Vec<f64>>()
        .iter()
        .sum()
}

/// `sum_i a_i b_i` in one thread: eight running sums (entry i into sum
/// i mod 8; the slices' common length) combined pairwise, then the tail:
/// eight independent additions in flight instead of one chain whose every
/// addition waits on the one before (1.5x faster on 1681 entries here).
/// Inlined, so that it is compiled for its caller's target features.
#[inline(always)]
pub fn dot_serial(x: &[f64], y: &[f64]) -> f64 {
    let len = x.len().min(y.len());
    let (x, y) = (&x[..len], &y[..len]);
    let mut acc = [0.0f64; 8];
    let (xc, yc) = (x.chunks_exact(8), y.chunks_exact(8));
    let (xr, yr) = (xc.remainder(), yc.remainder());
    for (x8, y8) in xc.zip(yc) {
        for k in 0..8 {
            acc[k] += x8[k] * y8[k];
        }
    }
    let tail: f64 = xr.iter().zip(yr).map(|(p, q)| p * q).sum();
    (((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]))) + tail
}

/// `out_i = f(i, out_i)` for every i, in parallel blocks of [`BLOCK`] (in
/// one thread for short vectors): element-wise, so the same for any thread
/// count.
pub fn update(out: &mut [f64], f: impl Fn(usize, f64) -> f64 + Sync) {
    let rows = |c: usize, chunk: &mut [f64]| {
        for (k, o) in chunk.iter_mut().enumerate() {
            *o = f(c * BLOCK + k, *o);
        }
    };
    if out.len() <= BLOCK {
        rows(0, out);
    } else {
        out.par_chunks_mut(BLOCK)
            .enumerate()
            .for_each(|(c, chunk)| rows(c, chunk));
    }
}

/// `f(i, row_i)` for every row of a CSR array `data` laid out by `offsets`
/// (row i is `data[offsets[i]..offsets[i + 1]]`), in parallel blocks of
/// [`ROWS`] rows (in one thread for a short list): each row is changed by
/// its own call alone, so the result is the same for any thread count. A
/// 1e7-particle Laplacian's 2e8 weights took ~0.4 s to scale on one thread.
pub fn for_each_row(offsets: &[usize], data: &mut [f64], f: impl Fn(usize, &mut [f64]) + Sync) {
    each_block(row_blocks(offsets, data), |(first, rows, piece)| {
        for (i, row) in rows_of(first, rows) {
            f(i, &mut piece[row]);
        }
    });
}

/// [`for_each_row`] over two CSR arrays of one layout at once (e.g. a
/// pattern's indices and its weights): `f(i, a_row_i, b_row_i)`.
pub fn for_each_row_pair<A: Send, B: Send>(
    offsets: &[usize],
    a: &mut [A],
    b: &mut [B],
    f: impl Fn(usize, &mut [A], &mut [B]) + Sync,
) {
    let blocks: Vec<_> = row_blocks(offsets, a)
        .into_iter()
        .zip(row_blocks(offsets, b))
        .map(|((first, rows, pa), (_, _, pb))| (first, rows, pa, pb))
        .collect();
    each_block(blocks, |(first, rows, pa, pb)| {
        for (i, row) in rows_of(first, rows) {
            f(i, &mut pa[row.clone()], &mut pb[row]);
        }
    });
}

/// The blocks of [`ROWS`] rows of a CSR array: each block's first row, its
/// offsets (its end included) and its part of `data` (none without rows).
#[allow(clippy::type_complexity)]
fn row_blocks<'a, T>(
    offsets: &'a [usize],
    data: &'a mut [T],
) -> Vec<(usize, &'a [usize], &'a mut [T])> {
    let n = offsets.len().saturating_sub(1);
    if n == 0 {
        return Vec::new(); // (no rows, or not even the leading offset)
    }
    let bounds: Vec<usize> = (0..=n.div_ceil(ROWS))
        .map(|c| offsets[(c * ROWS).min(n)])
        .collect();
    // (split_by reads only the bounds' differences)
    split_by(&mut data[bounds[0]..], &bounds, 1)
        .into_iter()
        .enumerate()
        .map(|(c, piece)| {
            (
                c * ROWS,
                &offsets[c * ROWS..=((c + 1) * ROWS).min(n)],
                piece,
            )
        })
        .collect()
}

/// Each row of a block from [`row_blocks`] (its first row, its offsets) with
/// its range in the block's part of the data.
fn rows_of(
    first: usize,
    rows: &[usize],
) -> impl Iterator<Item = (usize, std::ops::Range<usize>)> + '_ {
    let base = rows[0];
    rows.windows(2)
        .enumerate()
        .map(move |(k, w)| (first + k, w[0] - base..w[1] - base))
}

/// `f` on every block, in parallel when there are several.
fn each_block<P: Send>(blocks: Vec<P>, f: impl Fn(P) + Sync) {
    if blocks.len() <= 1 {
        blocks.into_iter().for_each(f);
    } else {
        blocks.into_par_iter().for_each(&f);
    }
}

/// The largest |j - i| over a CSR pattern (its bandwidth), rows scanned in
/// parallel blocks (a maximum: the same for any thread count).
pub fn bandwidth(offsets: &[usize], indices: &[u32]) -> usize {
    let n = offsets.len().saturating_sub(1);
    let rows = |first: usize, last: usize| {
        let mut bw = 0usize;
        for i in first..last {
            for &j in &indices[offsets[i]..offsets[i + 1]] {
                bw = bw.max((j as usize).abs_diff(i));
            }
        }
        bw
    };
    if n <= ROWS {
        return rows(0, n);
    }
    (0..n.div_ceil(ROWS))
        .into_par_iter()
        .map(|c| rows(c * ROWS, ((c + 1) * ROWS).min(n)))
        .max()
        .unwrap_or(0)
}

/// Split `data` into consecutive mutable pieces, piece c covering
/// `bounds[c] * stride .. bounds[c + 1] * stride`.
pub fn split_by<'a, T>(data: &'a mut [T], bounds: &[usize], stride: usize) -> Vec<&'a mut [T]> {
    let mut pieces = Vec::with_capacity(bounds.len().saturating_sub(1));
    let mut rest = data;
    for w in bounds.windows(2) {
        let (head, tail) = rest.split_at_mut((w[1] - w[0]) * stride);
        pieces.push(head);
        rest = tail;
    }
    pieces
}

/// Sum of `data` read once in parallel blocks (combined in block order): the
/// benchmarks time it to measure the machine's memory read bandwidth, the
/// roofline of a stencil apply.
pub fn stream_sum(data: &[f64]) -> f64 {
    data.par_chunks(1 << 16)
        .map(|c| {
            let mut acc = [0.0f64; 8];
            let mut it = c.chunks_exact(8);
            for b in &mut it {
                for k in 0..8 {
                    acc[k] += b[k];
                }
            }
            acc.iter().sum::<f64>() + it.remainder().iter().sum::<f64>()
        })
        .collect::<Vec<f64>>()
        .iter()
        .sum()
}

/// `f` run on a pool of `threads` threads (for the unit tests that check
/// that a result does not depend on the thread count).
#[cfg(test)]
pub(crate) fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool for a test")
        .install(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The blocked, eight-way dot product: exact on integers, the same bits
    /// for any thread count, and a plain sum's value to round-off.
    #[test]
    fn dot_is_exact_on_integers_and_the_same_for_any_thread_count() {
        for n in [0, 1, 7, 8, 9, 1000, BLOCK, 3 * BLOCK + 5] {
            let a: Vec<f64> = (0..n).map(|i| (i % 17) as f64 - 8.0).collect();
            let b: Vec<f64> = (0..n).map(|i| (i % 5) as f64 + 1.0).collect();
            let exact: i64 = (0..n)
                .map(|i| ((i % 17) as i64 - 8) * ((i % 5) as i64 + 1))
                .sum();
            assert_eq!(dot(&a, &b), exact as f64, "n = {n}");
            let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
            let plain: f64 = x.iter().zip(&b).map(|(p, q)| p * q).sum();
            let bits: Vec<u64> = [1, 2, 3]
                .iter()
                .map(|&t| on_threads(t, || dot(&x, &b)).to_bits())
                .collect();
            assert!(bits.iter().all(|&v| v == bits[0]), "n = {n}");
            let scale: f64 = x.iter().zip(&b).map(|(p, q)| (p * q).abs()).sum();
            assert!(
                (f64::from_bits(bits[0]) - plain).abs() <= 1e-14 * scale.max(1.0),
                "n = {n}"
            );
        }
    }

    /// A CSR pattern of `n` rows with 0 to 6 entries each (empty rows
    /// included), column j = i + (k * 37 % 11) - 5 clipped to the rows.
    fn pattern(n: usize) -> (Vec<usize>, Vec<u32>) {
        let mut offsets = vec![0];
        let mut indices = Vec::new();
        for i in 0..n {
            for k in 0..(i * 7 % 13) % 7 {
                indices.push((i + k * 37 % 11).saturating_sub(5).min(n - 1) as u32);
            }
            offsets.push(indices.len());
        }
        (offsets, indices)
    }

    /// Every row is visited once, with its own index and exactly its own
    /// entries, on one block and on many, on any thread count; the
    /// bandwidth is the brute-force maximum.
    #[test]
    fn row_by_row_visits_each_row_once_and_the_bandwidth_is_the_largest_offset() {
        for_each_row(&[], &mut [], |_, _| unreachable!());
        for_each_row(&[0], &mut [], |_, _| unreachable!());
        for_each_row_pair(
            &[0],
            &mut [0u32; 0],
            &mut [0.0f64; 0],
            |_, _, _| unreachable!(),
        );
        assert_eq!(bandwidth(&[], &[]), 0);
        for n in [1, 5, ROWS, ROWS + 1, 3 * ROWS + 17] {
            let (offsets, indices) = pattern(n);
            let expected: Vec<f64> = (0..n)
                .flat_map(|i| (offsets[i]..offsets[i + 1]).map(move |k| (i * 1000 + k) as f64))
                .collect();
            let brute = (0..n)
                .flat_map(|i| {
                    indices[offsets[i]..offsets[i + 1]]
                        .iter()
                        .map(move |&j| (j as usize).abs_diff(i))
                })
                .max()
                .unwrap_or(0);
            for threads in [1, 2, 3] {
                let mut data = vec![-1.0; indices.len()];
                let bw = on_threads(threads, || {
                    for_each_row(&offsets, &mut data, |i, row| {
                        for (k, w) in row.iter_mut().enumerate() {
                            assert_eq!(*w, -1.0, "row {i} visited twice");
                            *w = (i * 1000 + offsets[i] + k) as f64;
                        }
                    });
                    bandwidth(&offsets, &indices)
                });
                assert_eq!(data, expected, "n = {n}, {threads} threads");
                assert_eq!(bw, brute, "n = {n}, {threads} threads");
                // the pair version: both arrays' rows, with their index
                let (mut rows, mut tags) = (indices.clone(), vec![-1.0; indices.len()]);
                on_threads(threads, || {
                    for_each_row_pair(&offsets, &mut rows, &mut tags, |i, r, t| {
                        assert_eq!(r, &indices[offsets[i]..offsets[i + 1]]);
                        for (k, w) in t.iter_mut().enumerate() {
                            assert_eq!(*w, -1.0, "row {i} visited twice");
                            *w = (i * 1000 + offsets[i] + k) as f64;
                        }
                        r.reverse();
                    })
                });
                assert_eq!(tags, expected, "pair, n = {n}, {threads} threads");
                for i in 0..n {
                    let mut r = rows[offsets[i]..offsets[i + 1]].to_vec();
                    r.reverse();
                    assert_eq!(r, &indices[offsets[i]..offsets[i + 1]]);
                }
            }
        }
    }
}
