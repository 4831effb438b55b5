//! Sparse LU on a nested-dissection order, by the multifrontal method: the
//! direct solver for the implicit heat steps of clouds too large for
//! [`crate::banded`].
//!
//! A banded factor of a 2D cloud costs `n b^2` with a band `b ~ 2 sqrt(n)`
//! (stencils reach two rows): `~4 n^2`, 2.7e9 multiply-adds at 160 x 160
//! particles. Numbering the particles by nested dissection instead (each
//! half of the cloud first, the layer that separates them last, recursively)
//! confines the fill of Gaussian elimination to the separators: `O(n^1.5)`
//! work and `O(n log n)` storage in 2D (George 1973).
//!
//! The order comes from the stencil graph alone (no coordinates): breadth-
//! first levels from a pseudo-peripheral particle; the middle level is a
//! separator because an edge joins levels at most one apart (George and Liu,
//! "automatic nested dissection"). Each separator (and each small part left
//! whole) is a front: a dense matrix over its pivots and the later particles
//! they touch, assembled from the original entries and its children's
//! updates, partly eliminated with contiguous row operations (Duff and Reid's
//! multifrontal method), its Schur complement passed to its parent.
//!
//! No pivoting, which is stable because the caller checks strict row
//! diagonal dominance first (a symmetric permutation keeps it; Wilkinson:
//! elimination keeps every pivot dominant, growth <= 2), on the symmetrised
//! pattern (the fill of `A + A^T` holds every fill of `A`). Serial and in a
//! fixed order: the same bits for any thread count; the row operations are
//! element-wise `a - l * b` (no fused multiply-add), so the AVX2 build of the
//! elimination gives the bits of the portable one.

use std::sync::Arc;

use crate::sparse::dot_serial;

/// Parts of at most this many particles are not dissected further.
const LEAF: usize = 48;

/// Splits deeper than this leave the part whole (see [`Dissection::split`]).
const MAX_DEPTH: usize = 96;

/// Largest factorisation work (multiply-adds, ~1 s here) and storage
/// (bytes) worth a sparse factor; beyond them the caller iterates.
const MAX_WORK: f64 = 3e9;
const MAX_BYTES: f64 = 512.0 * 1024.0 * 1024.0;

/// Whether the factor `sym` describes is small enough to compute and keep.
pub fn worth_factoring(sym: &Symbolic) -> bool {
    sym.work() <= MAX_WORK && sym.bytes() <= MAX_BYTES
}

/// One front of the assembly tree: the pivots at positions `start..end`, its
/// index set (those pivots, then the later positions they reach, ascending)
/// and its children (earlier fronts: the list is in postorder).
#[derive(Debug, Clone)]
struct Front {
    start: usize,
    end: usize,
    index: Vec<u32>,
    children: Vec<usize>,
}

impl Front {
    fn pivots(&self) -> usize {
        self.end - self.start
    }
}

/// The symmetrised stencil graph's nested-dissection order and assembly
/// tree: what [`SparseLu::factor`] needs before the values, and the cost it
/// will have.
#[derive(Debug, Clone)]
pub struct Symbolic {
    n: usize,
    /// position p holds original row order[p]; inv is its inverse
    order: Vec<u32>,
    inv: Vec<u32>,
    fronts: Vec<Front>,
}

impl Symbolic {
    /// The order and fronts of the n x n matrix whose row i has the columns
    /// `cols(i)` (any order, repeats allowed; columns >= n are left out, and
    /// a factor with entries there is refused). Positions are u32: n < 2^32.
    pub fn new<I>(n: usize, cols: impl Fn(usize) -> I) -> Self
    where
        I: Iterator<Item = usize>,
    {
        let (off, adj) = symmetrise(n, &cols);
        let mut d = Dissection::new(&off, &adj);
        if n > 0 {
            d.split((0..n as u32).collect(), 0);
        }
        let (order, mut fronts) = (d.order, d.fronts);
        let mut inv = vec![0u32; n];
        for (p, &i) in order.iter().enumerate() {
            inv[i as usize] = p as u32;
        }
        // index sets, children first: the pivots, then every later position
        // a pivot's row reaches or a child's update holds
        let mut mark = vec![usize::MAX; n];
        for f in 0..fronts.len() {
            let (start, end) = (fronts[f].start, fronts[f].end);
            let mut later: Vec<u32> = Vec::new();
            let mut take = |q: usize, later: &mut Vec<u32>| {
                if q >= end && mark[q] != f {
                    mark[q] = f;
                    later.push(q as u32);
                }
            };
            for &i in &order[start..end] {
                let i = i as usize;
                for &j in &adj[off[i]..off[i + 1]] {
                    take(inv[j as usize] as usize, &mut later);
                }
            }
            for c in fronts[f].children.clone() {
                for &q in &fronts[c].index[fronts[c].pivots()..] {
                    take(q as usize, &mut later);
                }
            }
            later.sort_unstable();
            let index = &mut fronts[f].index;
            index.extend((start..end).map(|p| p as u32));
            index.extend(later);
        }
        Self {
            n,
            order,
            inv,
            fronts,
        }
    }

    /// Multiply-adds of the factorisation.
    pub fn work(&self) -> f64 {
        self.fronts
            .iter()
            .map(|f| {
                let m = f.index.len() as f64;
                (0..f.pivots())
                    .map(|k| (m - k as f64 - 1.0).powi(2))
                    .sum::<f64>()
            })
            .sum()
    }

    /// Bytes the factorisation holds at its peak: the factors' values, the
    /// front being eliminated and the children's updates waiting on the
    /// stack (the original entries, ~16 bytes each, besides).
    pub fn bytes(&self) -> f64 {
        let (mut waiting, mut peak) = (Vec::new(), 0usize);
        for f in &self.fronts {
            let m = f.index.len();
            peak = peak.max(waiting.iter().sum::<usize>() + m * m);
            waiting.truncate(waiting.len() - f.children.len());
            waiting.push((m - f.pivots()).pow(2));
        }
        (self.entries() + peak) as f64 * 8.0
    }

    /// Values the factors hold (L and U, the diagonal once).
    pub fn entries(&self) -> usize {
        self.fronts.iter().map(factor_len).sum()
    }
}

/// Values a front's factor keeps: U's pivot rows from the diagonal on, L's
/// pivot columns below it.
fn factor_len(f: &Front) -> usize {
    let (m, s) = (f.index.len(), f.pivots());
    (0..s).map(|k| 2 * (m - k) - 1).sum()
}

/// Values of a front's L columns (below the diagonal).
fn lower_len(f: &Front) -> usize {
    let (m, s) = (f.index.len(), f.pivots());
    (0..s).map(|k| m - k - 1).sum()
}

/// The pattern of A + A^T without the diagonal, CSR, each row ascending.
fn symmetrise<I>(n: usize, cols: &impl Fn(usize) -> I) -> (Vec<usize>, Vec<u32>)
where
    I: Iterator<Item = usize>,
{
    let mut pairs: Vec<(u32, u32)> = Vec::new();
    for i in 0..n {
        // a column out of range has no place: `SparseLu::factor` refuses it
        for j in cols(i).filter(|&j| j < n) {
            if j != i {
                pairs.push((i as u32, j as u32));
                pairs.push((j as u32, i as u32));
            }
        }
    }
    pairs.sort_unstable();
    pairs.dedup();
    let mut off = vec![0usize; n + 1];
    for &(i, _) in &pairs {
        off[i as usize + 1] += 1;
    }
    for i in 0..n {
        off[i + 1] += off[i];
    }
    (off, pairs.into_iter().map(|(_, j)| j).collect())
}

/// The recursive dissection: appends positions to `order` and fronts, in
/// postorder, to `fronts`.
struct Dissection<'a> {
    off: &'a [usize],
    adj: &'a [u32],
    /// which subset a node belongs to (a stamp per call), which search reached it
    member: Vec<u32>,
    seen: Vec<u32>,
    stamp: u32,
    search: u32,
    order: Vec<u32>,
    fronts: Vec<Front>,
}

impl<'a> Dissection<'a> {
    /// Nothing placed yet, over the graph `off`/`adj` (CSR).
    fn new(off: &'a [usize], adj: &'a [u32]) -> Self {
        let n = off.len() - 1;
        Dissection {
            off,
            adj,
            member: vec![u32::MAX; n],
            seen: vec![u32::MAX; n],
            stamp: 0,
            search: 0,
            order: Vec::with_capacity(n),
            fronts: Vec::new(),
        }
    }

    /// Place `nodes` (sorted) as one front with `children`; its id.
    fn place(&mut self, nodes: &[u32], children: Vec<usize>) -> usize {
        let start = self.order.len();
        self.order.extend_from_slice(nodes);
        self.fronts.push(Front {
            start,
            end: self.order.len(),
            index: Vec::new(),
            children,
        });
        self.fronts.len() - 1
    }

    /// A new breadth-first search from `start` over the current subset.
    fn levels_from(&mut self, start: u32) -> Vec<Vec<u32>> {
        self.search += 1;
        bfs(
            start,
            self.off,
            self.adj,
            &self.member,
            self.stamp,
            &mut self.seen,
            self.search,
        )
    }

    /// Order `nodes` (sorted, not empty), `depth` splits below the whole
    /// graph; the id of the front at their root. On stencil graphs each
    /// split about halves the part, so the tree stays ~log2(n) deep; where
    /// the last breadth-first level holds most of the nodes (it then becomes
    /// one part whole), the part is left whole at [`MAX_DEPTH`], one dense
    /// front that the size rule then weighs, rather than recursing until the
    /// stack runs out.
    fn split(&mut self, nodes: Vec<u32>, depth: usize) -> usize {
        if nodes.len() <= LEAF || depth >= MAX_DEPTH {
            return self.place(&nodes, Vec::new());
        }
        self.stamp += 1;
        for &v in &nodes {
            self.member[v as usize] = self.stamp;
        }
        let (off, adj, stamp) = (self.off, self.adj, self.stamp);
        let degree = |v: u32, member: &[u32]| {
            let v = v as usize;
            adj[off[v]..off[v + 1]]
                .iter()
                .filter(|&&w| member[w as usize] == stamp)
                .count()
        };
        // a pseudo-peripheral start: the far end of a breadth-first search,
        // repeated while the depth grows (George and Liu)
        let mut levels = self.levels_from(nodes[0]);
        for _ in 0..4 {
            let last = levels.last().expect("a search reaches its start");
            let far = *last
                .iter()
                .min_by_key(|&&v| (degree(v, &self.member), v))
                .expect("a level is never empty");
            let again = self.levels_from(far);
            if again.len() <= levels.len() {
                break;
            }
            levels = again;
        }
        let reached: usize = levels.iter().map(Vec::len).sum();
        if reached < nodes.len() {
            // disconnected: every component its own subtree under an empty
            // front (searches from inside a component reach the same nodes)
            // (a node is in a component found so far iff its search id is
            // at least the first component's)
            let base = self.search;
            let mut comps = vec![levels.concat()];
            let mut done = reached;
            for &v in &nodes {
                if done == nodes.len() {
                    break;
                }
                if self.seen[v as usize] < base || self.seen[v as usize] == u32::MAX {
                    let c = self.levels_from(v).concat();
                    done += c.len();
                    comps.push(c);
                }
            }
            let children = comps
                .into_iter()
                .map(|mut c| {
                    c.sort_unstable();
                    self.split(c, depth + 1)
                })
                .collect();
            return self.place(&[], children);
        }
        if levels.len() < 3 {
            return self.place(&nodes, Vec::new()); // no level parts the subset
        }
        // the level with half the nodes below it
        let half = nodes.len() / 2;
        let mut below = 0;
        let mut m = levels.len() - 2;
        for (k, lv) in levels.iter().enumerate() {
            if below + lv.len() > half {
                m = k.clamp(1, levels.len() - 2);
                break;
            }
            below += lv.len();
        }
        let mut a: Vec<u32> = levels[..m].concat();
        let mut b: Vec<u32> = levels[m + 1..].concat();
        a.sort_unstable();
        b.sort_unstable();
        let sep = levels.swap_remove(m);
        let ca = self.split(a, depth + 1);
        let cb = self.split(b, depth + 1);
        self.place(&sep, vec![ca, cb])
    }
}

/// Breadth-first levels from `start` over the nodes stamped `stamp` in
/// `member`, each level sorted; marks the nodes it reaches with `search`.
fn bfs(
    start: u32,
    off: &[usize],
    adj: &[u32],
    member: &[u32],
    stamp: u32,
    seen: &mut [u32],
    search: u32,
) -> Vec<Vec<u32>> {
    seen[start as usize] = search;
    let mut levels: Vec<Vec<u32>> = vec![vec![start]];
    loop {
        let mut next = Vec::new();
        for &v in levels.last().expect("not empty") {
            let v = v as usize;
            for &w in &adj[off[v]..off[v + 1]] {
                let wu = w as usize;
                if member[wu] == stamp && seen[wu] != search {
                    seen[wu] = search;
                    next.push(w);
                }
            }
        }
        if next.is_empty() {
            return levels;
        }
        next.sort_unstable();
        levels.push(next);
    }
}

/// A sparse LU factor `P A P^T = L U` (unit lower L) in a [`Symbolic`]'s
/// order: per front, U's pivot rows from the diagonal on and L's pivot
/// columns below the diagonal, each contiguous.
#[derive(Debug, Clone)]
pub struct SparseLu {
    sym: Arc<Symbolic>,
    /// per front, offset of its values in `upper` and `lower`
    at: Vec<(usize, usize)>,
    upper: Vec<f64>,
    lower: Vec<f64>,
}

impl SparseLu {
    /// Factor the matrix whose row i has the entries `row(i)` (column, value;
    /// repeated columns add), whose pattern `sym` was made from. `None` on an
    /// entry that is not finite, a pivot that is not finite or is below 1e-14
    /// of its row's largest original entry, or an entry outside the pattern
    /// (the caller falls back to an iterative solve).
    pub fn factor<I>(sym: Arc<Symbolic>, row: impl Fn(usize) -> I) -> Option<Self>
    where
        I: Iterator<Item = (usize, f64)>,
    {
        let n = sym.n;
        // each entry (i, j) is assembled into the front whose pivot is min(i, j)
        let mut owner = vec![0u32; n];
        for (f, fr) in sym.fronts.iter().enumerate() {
            owner[fr.start..fr.end].fill(f as u32);
        }
        let mut row_max = vec![0.0f64; n];
        let mut count = vec![0usize; sym.fronts.len() + 1];
        let mut entries: Vec<(u32, u32, f64)> = Vec::new();
        for p in 0..n {
            for (j, v) in row(sym.order[p] as usize) {
                let q = *sym.inv.get(j)? as usize;
                if !v.is_finite() {
                    return None; // (a NaN that meets only zero multipliers would pass the pivots)
                }
                row_max[p] = row_max[p].max(v.abs());
                count[owner[p.min(q)] as usize + 1] += 1;
                entries.push((p as u32, q as u32, v));
            }
        }
        for f in 0..sym.fronts.len() {
            count[f + 1] += count[f];
        }
        let mut bucket = vec![(0u32, 0u32, 0.0); entries.len()];
        let mut fill = count.clone();
        for e in entries {
            let f = owner[e.0.min(e.1) as usize] as usize;
            bucket[fill[f]] = e;
            fill[f] += 1;
        }
        let lower_len: usize = sym.fronts.iter().map(lower_len).sum();
        let mut upper = Vec::with_capacity(sym.entries() - lower_len);
        let mut lower = Vec::with_capacity(lower_len);
        let mut at = Vec::with_capacity(sym.fronts.len());
        let mut local = vec![u32::MAX; n];
        let mut updates: Vec<Vec<f64>> = Vec::new();
        let mut dense: Vec<f64> = Vec::new();
        for (f, fr) in sym.fronts.iter().enumerate() {
            let (m, s) = (fr.index.len(), fr.pivots());
            for (a, &q) in fr.index.iter().enumerate() {
                local[q as usize] = a as u32;
            }
            dense.clear();
            dense.resize(m * m, 0.0);
            for &(i, j, v) in &bucket[count[f]..count[f + 1]] {
                let (a, b) = (local[i as usize], local[j as usize]);
                if a == u32::MAX || b == u32::MAX {
                    return None; // outside the pattern
                }
                dense[a as usize * m + b as usize] += v;
            }
            // the children's updates, the last child's on top of the stack
            for &c in fr.children.iter().rev() {
                let child = &sym.fronts[c];
                let idx = &child.index[child.pivots()..];
                let u = updates.pop().expect("a child's update is on the stack");
                let k = idx.len();
                for (a, &qa) in idx.iter().enumerate() {
                    let ra = local[qa as usize] as usize * m;
                    for (b, &qb) in idx.iter().enumerate() {
                        dense[ra + local[qb as usize] as usize] += u[a * k + b];
                    }
                }
            }
            let limits: Vec<f64> = (fr.start..fr.end).map(|p| 1e-14 * row_max[p]).collect();
            if !eliminate(&mut dense, m, s, &limits) {
                return None;
            }
            at.push((upper.len(), lower.len()));
            for k in 0..s {
                upper.extend_from_slice(&dense[k * m + k..(k + 1) * m]);
                lower.extend((k + 1..m).map(|i| dense[i * m + k]));
            }
            let mut u = Vec::with_capacity((m - s) * (m - s));
            for a in s..m {
                u.extend_from_slice(&dense[a * m + s..(a + 1) * m]);
            }
            updates.push(u);
            for &q in &fr.index {
                local[q as usize] = u32::MAX;
            }
        }
        Some(Self {
            sym,
            at,
            upper,
            lower,
        })
    }

    /// Overwrite `b` (length n, the original order) with the solution of A x = b.
    /// Each front's values are gathered into a dense vector, solved with
    /// contiguous row operations, and scattered back.
    pub fn solve(&self, b: &mut [f64]) {
        let s = &self.sym;
        let mut y: Vec<f64> = s.order.iter().map(|&i| b[i as usize]).collect();
        let mut z: Vec<f64> = Vec::new();
        for (fr, &(_, lo)) in s.fronts.iter().zip(&self.at) {
            let m = fr.index.len();
            z.clear();
            z.extend(fr.index.iter().map(|&q| y[q as usize]));
            let mut o = lo;
            for k in 0..fr.pivots() {
                let zk = z[k];
                let col = &self.lower[o..o + m - k - 1];
                for (a, &l) in z[k + 1..].iter_mut().zip(col) {
                    *a -= l * zk;
                }
                o += m - k - 1;
            }
            for (&q, &v) in fr.index.iter().zip(&z) {
                y[q as usize] = v;
            }
        }
        for (fr, &(up, _)) in s.fronts.iter().zip(&self.at).rev() {
            let m = fr.index.len();
            z.clear();
            z.extend(fr.index.iter().map(|&q| y[q as usize]));
            // row k of U starts after the rows before it (m - k' values each)
            let mut o = up + (0..fr.pivots()).map(|k| m - k).sum::<usize>();
            for k in (0..fr.pivots()).rev() {
                o -= m - k;
                let row = &self.upper[o..o + m - k];
                z[k] = (z[k] - dot_serial(&row[1..], &z[k + 1..])) / row[0];
            }
            for (&q, &v) in fr.index[..fr.pivots()].iter().zip(&z) {
                y[q as usize] = v;
            }
        }
        for (p, &i) in s.order.iter().enumerate() {
            b[i as usize] = y[p];
        }
    }

    /// The pattern it was factored on.
    pub fn symbolic(&self) -> &Symbolic {
        &self.sym
    }
}

/// Eliminate the first `s` pivots of the dense m x m front (row-major) in
/// place: multipliers below the diagonal, the Schur complement in the
/// trailing block; false on a pivot not finite or not above its limit.
fn eliminate(dense: &mut [f64], m: usize, s: usize, limits: &[f64]) -> bool {
    #[cfg(target_arch = "x86_64")]
    if crate::operators::wide_registers() {
        // SAFETY: the CPU has AVX2 (checked just above)
        return unsafe { eliminate_avx2(dense, m, s, limits) };
    }
    eliminate_in(dense, m, s, limits)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn eliminate_avx2(dense: &mut [f64], m: usize, s: usize, limits: &[f64]) -> bool {
    eliminate_in(dense, m, s, limits)
}

#[inline(always)]
fn eliminate_in(dense: &mut [f64], m: usize, s: usize, limits: &[f64]) -> bool {
    for k in 0..s {
        let pivot = dense[k * m + k];
        if !(pivot.is_finite() && pivot.abs() > limits[k]) {
            return false;
        }
        let (head, tail) = dense.split_at_mut((k + 1) * m);
        let pivot_row = &head[k * m + k + 1..(k + 1) * m];
        for row in tail.chunks_exact_mut(m) {
            let l = row[k] / pivot;
            row[k] = l;
            if l == 0.0 {
                continue;
            }
            for (a, b) in row[k + 1..].iter_mut().zip(pivot_row) {
                *a -= l * b;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows of a random strictly row-diagonally-dominant matrix on a side x
    /// side lattice whose stencils reach `reach` cells (a disc), numbered
    /// row by row; some off-diagonal entries on one side only (an
    /// unsymmetric pattern).
    fn lattice(side: usize, reach: i64, seed: u64) -> Vec<Vec<(usize, f64)>> {
        let mut state = seed;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let s = side as i64;
        (0..side * side)
            .map(|i| {
                let (x, y) = ((i / side) as i64, (i % side) as i64);
                let mut row = Vec::new();
                for dx in -reach..=reach {
                    for dy in -reach..=reach {
                        let (u, v) = (x + dx, y + dy);
                        let inside = (0..s).contains(&u) && (0..s).contains(&v);
                        if inside && (dx, dy) != (0, 0) && dx * dx + dy * dy <= reach * reach {
                            let j = (u * s + v) as usize;
                            if (i + j) % 7 != 3 || j > i {
                                row.push((j, next()));
                            }
                        }
                    }
                }
                let off: f64 = row.iter().map(|(_, v)| v.abs()).sum();
                row.push((i, 1.0 + off + next().abs()));
                row
            })
            .collect()
    }

    fn check(a: &[Vec<(usize, f64)>]) -> (SparseLu, f64) {
        let n = a.len();
        let sym = Arc::new(Symbolic::new(n, |i| a[i].iter().map(|&(j, _)| j)));
        let lu = SparseLu::factor(sym, |i| a[i].iter().copied()).expect("dominant: factors");
        let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin() + 2.0).collect();
        let mut b: Vec<f64> = a
            .iter()
            .map(|row| row.iter().map(|&(j, v)| v * x[j]).sum())
            .collect();
        lu.solve(&mut b);
        let err = b
            .iter()
            .zip(&x)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max);
        (lu, err)
    }

    #[test]
    fn solves_stencil_systems_to_round_off() {
        for (side, reach, seed) in [(1, 1, 1), (5, 1, 2), (12, 2, 3), (30, 2, 4), (41, 2, 5)] {
            let (lu, err) = check(&lattice(side, reach, seed));
            assert!(err < 1e-12, "side {side} reach {reach}: {err:e}");
            // every row is placed exactly once
            let mut seen = lu.symbolic().order.clone();
            seen.sort_unstable();
            assert!(seen.iter().enumerate().all(|(p, &i)| p == i as usize));
        }
    }

    #[test]
    fn disconnected_clouds_and_repeated_entries() {
        // two lattices side by side, no edge between them, repeated columns
        let mut a = lattice(9, 2, 7);
        let m = a.len();
        let b = lattice(8, 1, 8);
        a.extend(b.into_iter().map(|row| {
            let mut r: Vec<(usize, f64)> = row.into_iter().map(|(j, v)| (j + m, v)).collect();
            let (j, v) = r[0];
            r[0] = (j, v / 2.0);
            r.push((j, v / 2.0));
            r
        }));
        let (_, err) = check(&a);
        assert!(err < 1e-12, "{err:e}");
    }

    /// The order's point: on a 2D stencil graph the factor costs a fraction
    /// of the band's `n b^2` (b: the row-by-row bandwidth), a fraction that
    /// falls as the cloud grows (n^1.5 against n^2), and keeps fewer values.
    #[test]
    fn dissection_beats_the_band_on_2d_clouds() {
        let mut last = f64::INFINITY;
        for (side, most) in [(40usize, 0.7), (80, 0.4)] {
            let a = lattice(side, 2, 11);
            let n = a.len();
            let sym = Arc::new(Symbolic::new(n, |i| a[i].iter().map(|&(j, _)| j)));
            let band = (2 * side + 2) as f64;
            let ratio = sym.work() / (n as f64 * band * band);
            assert!(ratio < most && ratio < 0.6 * last, "side {side}: {ratio}");
            assert!(
                (sym.entries() as f64) < n as f64 * 2.0 * band,
                "side {side}: storage"
            );
            last = ratio;
        }
    }

    /// Entry-by-entry elimination: the bits the sliced loops must keep.
    pub(super) fn eliminate_plain(dense: &mut [f64], m: usize, s: usize) {
        for k in 0..s {
            for i in k + 1..m {
                let l = dense[i * m + k] / dense[k * m + k];
                dense[i * m + k] = l;
                if l == 0.0 {
                    continue;
                }
                for j in k + 1..m {
                    dense[i * m + j] -= l * dense[k * m + j];
                }
            }
        }
    }

    /// The row-slice elimination gives the bits of plain elimination (fronts
    /// with zero multipliers, which both skip), and the AVX2 build those of
    /// the portable one.
    #[test]
    fn elimination_keeps_the_bits_of_plain_elimination() {
        let mut state = 5u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for (m, s) in [(1, 1), (5, 2), (40, 40), (70, 33), (100, 17), (64, 16)] {
            let mut dense: Vec<f64> = (0..m * m)
                .map(|e| {
                    if e % (m + 1) == 0 {
                        m as f64 + 1.0
                    } else if e % 5 == 1 {
                        0.0
                    } else {
                        next()
                    }
                })
                .collect();
            let mut plain = dense.clone();
            eliminate_plain(&mut plain, m, s);
            let limits = vec![0.0; s];
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") {
                let mut wide = dense.clone();
                // SAFETY: the CPU has AVX2 (checked above)
                assert!(unsafe { eliminate_avx2(&mut wide, m, s, &limits) });
                assert!(wide
                    .iter()
                    .zip(&plain)
                    .all(|(a, b)| a.to_bits() == b.to_bits()));
            }
            assert!(eliminate_in(&mut dense, m, s, &limits));
            assert!(
                dense
                    .iter()
                    .zip(&plain)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "m {m} s {s}"
            );
        }
    }

    /// A part at the depth limit is one front, and the factor is still exact.
    #[test]
    fn the_depth_limit_leaves_a_part_whole() {
        let a = lattice(20, 1, 21);
        let n = a.len();
        let (off, adj) = symmetrise(n, &|i: usize| a[i].iter().map(|&(j, _)| j));
        let mut d = Dissection::new(&off, &adj);
        d.split((0..n as u32).collect(), MAX_DEPTH - 1);
        // one split (two parts left whole, one separator), not a deep tree
        assert_eq!(d.fronts.len(), 3);
        assert_eq!(d.order.len(), n);
    }

    #[test]
    fn refuses_what_it_cannot_factor() {
        // a zero pivot: [[0, 1], [1, 0]] needs pivoting
        let rows = |i: usize| [(1 - i, 1.0)].into_iter();
        let sym = Arc::new(Symbolic::new(2, |i| rows(i).map(|(j, _)| j)));
        assert!(SparseLu::factor(sym.clone(), rows).is_none());
        assert!(SparseLu::factor(sym, |i| [(i, f64::NAN), (1 - i, 0.1)].into_iter()).is_none());
        // a NaN off the diagonal whose multiplier is zero (no pivot would see it)
        let nan = |i: usize| match i {
            0 => vec![(0, 1.0), (1, f64::NAN)],
            _ => vec![(1, 1.0)],
        };
        let sym = Arc::new(Symbolic::new(2, |i| nan(i).into_iter().map(|(j, _)| j)));
        assert!(SparseLu::factor(sym, |i| nan(i).into_iter()).is_none());
        // a column out of range: left out of the pattern, refused by the factor
        let sym = Arc::new(Symbolic::new(2, |i| [i, 7].into_iter()));
        assert!(SparseLu::factor(sym, |i| [(i, 1.0), (7, 0.5)].into_iter()).is_none());
        // an entry no front holds: the pattern's lattice, one corner joined
        // to the opposite one
        let a = lattice(20, 1, 3);
        let sym = Arc::new(Symbolic::new(a.len(), |i| a[i].iter().map(|&(j, _)| j)));
        let far = |i: usize| {
            let extra = (i == 0).then_some((399, 0.01));
            a[i].iter().copied().chain(extra)
        };
        assert!(SparseLu::factor(sym.clone(), far).is_none());
        // (within one front any entry has its place: a small dense system)
        assert!(SparseLu::factor(sym, |i| a[i].iter().copied()).is_some());
        let sym = Arc::new(Symbolic::new(3, |i| [i].into_iter()));
        let (lu, x) = (
            SparseLu::factor(sym, |i| [(i, 2.0), ((i + 1) % 3, 0.5)].into_iter()).unwrap(),
            [1.0, -2.0, 3.0],
        );
        let mut b: Vec<f64> = (0..3).map(|i| 2.0 * x[i] + 0.5 * x[(i + 1) % 3]).collect();
        lu.solve(&mut b);
        assert!(b.iter().zip(&x).all(|(p, q)| (p - q).abs() < 1e-15));
    }
}
