//! Fused explicit (forward-Euler) steps of the heat balance.
//!
//! One pass per step does what the staged step did in four (Laplacian apply,
//! source and loss terms, update, finiteness check), in parallel over fixed
//! blocks of rows. When the scene has only conduction (no reaction, no surface
//! losses) and the neighbour pattern is banded (every neighbour index within
//! `bandwidth` of its row, as on a lattice or a cloud sorted by cells), up to
//! [`PASS`] steps are fused: each block streams its rows once as a wavefront,
//! computing step n+1 for row f, step n+2 for row f - lag, and so on, where the
//! lag (bandwidth plus a few rows) guarantees that every neighbour's previous
//! step is done while its stencil row and values are still in cache. The
//! weights are then read from memory once per pass, and the s steps of a
//! front are independent of each other, so the core overlaps them. Each block
//! recomputes the intermediate steps of the (s - 1) bandwidths of rows either
//! side of it (its halo), so the blocks need no synchronisation; s is the
//! largest step count whose halos stay within 1/8 of a block.
//!
//! The pass takes rows four at a time: a group of four rows with one stencil
//! shape (see [`super::groups`]; every interior group of a lattice) runs in
//! the lanes of a vector, each lane doing its row's additions in the row
//! kernel's order, with the neighbours' values and the weights read by plain
//! vector loads. Any other row runs alone, with its four accumulators in one
//! register and its neighbours' values gathered (on x86_64 CPUs with AVX2,
//! one instruction per four). Both give the portable code's bits.
//!
//! Every row's value is computed by the same arithmetic in the same order
//! whatever the blocking or the thread count, so results are bit-for-bit
//! identical for any number of threads, and the multi-step kernel gives the
//! same bits as single steps. The released and lost heat are summed per block of
//! [`ROWS`] rows and the block sums added in block order (no atomics).

use rayon::prelude::*;

use super::groups::{Groups, GROUP};
use super::{HeatSolver, Integrator, STEFAN_BOLTZMANN};
use crate::error::{CoreError, Result};
use crate::lane::{Lane, Portable};
use crate::rheology::GAS_CONSTANT;

/// Rows per parallel block of the single fused step (fixed: it sets the order
/// of the released/lost partial sums, not the thread count).
const ROWS: usize = 4096;

/// Steps fused into one pass over the stencils at most (conduction only).
const PASS: usize = 4;

/// Rows by which each step of a pass trails the one before it beyond the
/// bandwidth (see [`Pass::block`]).
const SLACK: usize = 16;

/// One row's Laplacian `sum_j w_ij t_j`, four accumulators combined in a fixed
/// order (the same arithmetic as [`crate::sparse::apply`]); `t` holds the
/// values of rows `base..base + t.len()`.
///
/// The caller guarantees every index is in that range: a [`NeighbourList`]
/// only holds indices below its length, and the multi-step halos extend
/// `(s - 1) bandwidth` rows either side of their block, the largest |j - i|
/// of the (immutable) pattern, measured when the solver was built.
///
/// [`NeighbourList`]: crate::neighbours::NeighbourList
#[inline(always)]
fn row(idx: &[u32], w: &[f64], t: &[f64], base: usize) -> f64 {
    debug_assert!(idx
        .iter()
        .all(|&j| j as usize >= base && (j as usize) < base + t.len()));
    // row j of the field sits at origin + j: wrapping arithmetic, as `origin`
    // itself may point before the slice (only in-range addresses are read)
    let origin = t.as_ptr().wrapping_sub(base);
    // SAFETY: base <= j < base + t.len() (see above)
    let at = |j: u32| unsafe { *origin.wrapping_add(j as usize) };
    let mut acc = [0.0f64; 4];
    let mut ic = idx.chunks_exact(4);
    let mut wc = w.chunks_exact(4);
    for (i4, w4) in (&mut ic).zip(&mut wc) {
        for k in 0..4 {
            acc[k] += w4[k] * at(i4[k]);
        }
    }
    let mut tail = 0.0;
    for (&j, &wj) in ic.remainder().iter().zip(wc.remainder()) {
        tail += wj * at(j);
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// [`row`] with the four accumulators in the lanes of `L` (lane k adds the
/// products of neighbours k, k + 4, ..., exactly as the scalar loop does, so
/// the bits are the same for any `L`).
#[inline(always)]
fn row_lanes<L: Lane<4>>(idx: &[u32], w: &[f64], t: &[f64], base: usize) -> f64 {
    debug_assert!(idx
        .iter()
        .all(|&j| j as usize >= base && (j as usize) < base + t.len()));
    // row j of the field sits at origin + j: wrapping arithmetic, as `origin`
    // itself may point before the slice (only in-range addresses are read)
    let origin = t.as_ptr().wrapping_sub(base);
    let mut acc = L::splat(0.0);
    let quads = idx.len() / 4;
    for q in 0..quads {
        // SAFETY: 4 q + 3 < idx.len() == w.len(); base <= j < base + t.len() (see above)
        unsafe {
            let w4 = L::load(w.as_ptr().add(4 * q));
            let t4 = L::gather(origin, idx.as_ptr().add(4 * q));
            acc = acc.add(w4.mul(t4));
        }
    }
    let mut tail = 0.0;
    for k in 4 * quads..idx.len() {
        // SAFETY: as above
        unsafe {
            tail += *w.get_unchecked(k) * *origin.wrapping_add(*idx.get_unchecked(k) as usize);
        }
    }
    let a = acc.to_array();
    (a[0] + a[1]) + (a[2] + a[3]) + tail
}

/// The rows of one block of a multi-step pass: `lo..hi` its own, `elo..ehi`
/// with the halos its intermediate steps recompute.
struct Span {
    lo: usize,
    hi: usize,
    elo: usize,
    ehi: usize,
}

/// What one multi-step pass reads (conduction only: no sources, no losses).
struct Pass<'a> {
    offsets: &'a [usize],
    indices: &'a [u32],
    w: &'a [f64],
    /// the shared groups of the same pattern
    groups: &'a Groups,
    fixed: &'a [bool],
    inv_cap: &'a [f64],
    dt: f64,
    bw: usize,
    n: usize,
    steps: usize,
}

impl<'a> Pass<'a> {
    /// A pass of `steps` steps over a CSR pattern; panics if the arrays do not
    /// fit one another (the solver builds them together, so they always do).
    #[allow(clippy::too_many_arguments)]
    fn new(
        offsets: &'a [usize],
        indices: &'a [u32],
        w: &'a [f64],
        groups: &'a Groups,
        fixed: &'a [bool],
        inv_cap: &'a [f64],
        dt: f64,
        bw: usize,
        steps: usize,
    ) -> Self {
        let n = fixed.len();
        assert!(
            offsets.len() == n + 1
                && offsets[n] == indices.len()
                && indices.len() == w.len()
                && groups.len() == n / GROUP
                && inv_cap.len() == n
                && (2..=PASS).contains(&steps)
        );
        debug_assert!(offsets.windows(2).all(|p| p[0] <= p[1]));
        Pass {
            offsets,
            indices,
            w,
            groups,
            fixed,
            inv_cap,
            dt,
            bw,
            n,
            steps,
        }
    }

    /// One block of the pass, on the AVX2 path where the CPU has it (same
    /// bits: see [`row_lanes`]). `out`: rows `lo..hi` after all the steps;
    /// `mid`: the intermediate steps, `steps - 1` runs of `ehi - elo` rows.
    /// False when some step made some row of the block or its halos invalid.
    fn run(&self, t: &[f64], out: &mut [f64], mid: &mut [f64], sp: &Span) -> bool {
        #[cfg(target_arch = "x86_64")]
        if crate::operators::wide_registers() && self.n <= i32::MAX as usize {
            // SAFETY: the CPU has AVX2 (checked at run time), and every
            // index fits the gather's signed 32-bit offsets
            return unsafe { self.run_avx2(t, out, mid, sp) };
        }
        self.block::<Portable<4>>(t, out, mid, sp)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn run_avx2(&self, t: &[f64], out: &mut [f64], mid: &mut [f64], sp: &Span) -> bool {
        self.block::<crate::lane::Avx>(t, out, mid, sp)
    }

    /// Row i after one step from `src` (rows `base..`): the arithmetic of
    /// [`HeatSolver::fused_step`] without sources.
    #[inline(always)]
    fn one<L: Lane<4>>(&self, src: &[f64], base: usize, i: usize) -> f64 {
        debug_assert!(i < self.n && i >= base && i - base < src.len());
        // SAFETY: i < n (the callers' ranges are clipped to the cloud, and to
        // the span `src` covers); `Pass::new` checked that offsets has n + 1
        // entries ending at indices.len() == w.len() and that fixed and
        // inv_cap have n; offsets are nondecreasing (a NeighbourList's CSR;
        // checked there in debug builds)
        unsafe {
            let ti = *src.get_unchecked(i - base);
            if *self.fixed.get_unchecked(i) {
                return ti;
            }
            let (s, e) = (
                *self.offsets.get_unchecked(i),
                *self.offsets.get_unchecked(i + 1),
            );
            let q = row_lanes::<L>(
                self.indices.get_unchecked(s..e),
                self.w.get_unchecked(s..e),
                src,
                base,
            );
            ti + self.dt * (q * *self.inv_cap.get_unchecked(i))
        }
    }

    /// Rows `r..r + 4` (group `r / 4`, shared: entries `e` of the groups)
    /// after one step from `src` (rows `base..`), written to `out`; false if
    /// one is invalid. Lane l does row r + l's arithmetic in [`Self::one`]'s
    /// order: its four accumulators take the products of neighbours k = l',
    /// l' + 4, ... (one vector per accumulator), then the tail, combined as
    /// [`row_lanes`] does.
    #[inline(always)]
    fn four<L: Lane<4>>(
        &self,
        src: &[f64],
        base: usize,
        r: usize,
        e: std::ops::Range<usize>,
        out: &mut [f64],
    ) -> bool {
        debug_assert!(
            r.is_multiple_of(GROUP) && e == self.groups.entries(r / GROUP) && out.len() == GROUP
        );
        debug_assert!(r >= base && r + GROUP <= base + src.len());
        // SAFETY: `e` indexes `first` and, four times over, `weights` (built
        // together); rows r..r + 4 < n, and row r + l's k-th neighbour is
        // j + l for row r's k-th neighbour j: the row kernel reads the same
        // values, which the caller guarantees lie in `src` (see [`row`])
        unsafe {
            let c = e.len();
            let origin = src.as_ptr().wrapping_sub(base);
            let idx = self.groups.first.as_ptr().add(e.start);
            let wt = self.groups.weights.as_ptr().add(GROUP * e.start);
            let term = |k: usize| {
                let v = L::load(origin.wrapping_add(*idx.add(k) as usize));
                L::load(wt.add(GROUP * k)).mul(v)
            };
            let mut acc = [L::splat(0.0); 4];
            let quads = c / 4;
            for q in 0..quads {
                for (m, a) in acc.iter_mut().enumerate() {
                    *a = a.add(term(4 * q + m));
                }
            }
            let mut tail = L::splat(0.0);
            for k in 4 * quads..c {
                tail = tail.add(term(k));
            }
            let lap = acc[0].add(acc[1]).add(acc[2].add(acc[3])).add(tail);
            let ti = L::load(origin.wrapping_add(r));
            let inv = L::load(self.inv_cap.as_ptr().add(r));
            let v = ti.add(L::splat(self.dt).mul(lap.mul(inv))).to_array();
            out.copy_from_slice(&v);
            v.iter().all(|&x| valid(x))
        }
    }

    /// The wavefront over one block: at front f, step 0 computes rows
    /// f..f + 4 and step k rows f - k lag..f - k lag + 4, whose neighbours'
    /// step-(k-1) values (rows up to f - k lag + 3 + bw) are done and still in
    /// cache. The lag is the bandwidth plus [`SLACK`] rows, rounded up to a
    /// multiple of four (so every front's rows are whole groups), and a step
    /// never waits on a value the step before it has only just computed. Step
    /// k covers the rows within (s - 1 - k) bandwidths of the block (clipped
    /// to the cloud); a shared group wholly inside that range runs as one
    /// vector ([`Self::four`]), any other row alone ([`Self::one`]).
    #[inline(always)]
    fn block<L: Lane<4>>(&self, t: &[f64], out: &mut [f64], mid: &mut [f64], sp: &Span) -> bool {
        let (s, bw) = (self.steps, self.bw);
        let lag = (bw + SLACK).next_multiple_of(GROUP);
        let span = sp.ehi - sp.elo;
        // rows a[k]..b[k] of step k
        let mut a = [0usize; PASS];
        let mut b = [0usize; PASS];
        for k in 0..s {
            let back = (s - 1 - k) * bw;
            a[k] = sp.lo.saturating_sub(back);
            b[k] = (sp.hi + back).min(self.n);
        }
        let (runs, _) = mid.split_at_mut((s - 1) * span);
        let mut ok = true;
        let first = sp.elo - sp.elo % GROUP;
        for f in (first..sp.hi + (s - 1) * lag).step_by(GROUP) {
            for k in 0..s {
                if f < k * lag {
                    break;
                }
                let g = f - k * lag;
                let (lo, hi) = (a[k].max(g), b[k].min(g + GROUP));
                if lo >= hi {
                    continue;
                }
                // step k reads the field (k = 0) or step k - 1's run, and
                // writes its own run or (the last step) the block's rows
                let (done, cur) = runs.split_at_mut(k * span);
                let (src, from): (&[f64], usize) = if k == 0 {
                    (t, 0)
                } else {
                    (&done[(k - 1) * span..], sp.elo)
                };
                let (dst, to): (&mut [f64], usize) = if k + 1 < s {
                    (&mut cur[..span], sp.elo)
                } else {
                    (&mut *out, sp.lo)
                };
                let e = if hi - lo == GROUP {
                    self.groups.entries(g / GROUP)
                } else {
                    0..0
                };
                if !e.is_empty() {
                    ok &= self.four::<L>(src, from, g, e, &mut dst[g - to..g - to + GROUP]);
                } else {
                    for r in lo..hi {
                        let v = self.one::<L>(src, from, r);
                        dst[r - to] = v;
                        ok &= valid(v);
                    }
                }
            }
        }
        ok
    }
}

/// A temperature a step may produce: finite and positive (K).
#[inline(always)]
fn valid(t: f64) -> bool {
    t.is_finite() && t > 0.0
}

impl HeatSolver {
    /// `steps` steps of `dt` seconds with `integrator`: forward Euler takes the
    /// fused path (up to [`PASS`] steps per pass where the scene allows it); the other
    /// integrators step one at a time through [`HeatSolver::step_with`].
    pub fn advance(&mut self, integrator: Integrator, dt: f64, steps: u64) -> Result<()> {
        super::check_dt(dt)?;
        if integrator != Integrator::ForwardEuler {
            for _ in 0..steps {
                self.step_with(integrator, dt)?;
            }
            return Ok(());
        }
        let mut left = steps;
        while left > 0 {
            let pass = (2..=left.min(PASS as u64) as usize)
                .rev()
                .find_map(|s| Some((s, self.pass_blocks(s)?)));
            match pass {
                Some((s, len)) => {
                    self.fused_pass(dt, s, len)?;
                    left -= s as u64;
                }
                None => {
                    self.fused_step(dt)?;
                    left -= 1;
                }
            }
        }
        Ok(())
    }

    /// True when a step only conducts heat (no source, no losses): the case
    /// the multi-step kernel handles.
    fn conduction_only(&self) -> bool {
        self.reaction.is_none() && self.area.iter().all(|a| *a == 0.0)
    }

    /// Block length for the `s`-step kernel, or None when it does not pay:
    /// not conduction-only, or the pattern's bandwidth is so wide that the
    /// halo each block recomputes (2 (s - 1) bandwidths of rows at the first
    /// step, fewer at the later ones) would exceed 1/8 of it.
    fn pass_blocks(&self, s: usize) -> Option<usize> {
        if !self.conduction_only() || s < 2 {
            return None;
        }
        let n = self.len();
        let blocks = rayon::current_num_threads().max(1);
        let len = n.div_ceil(blocks);
        (blocks == 1 || 16 * (s - 1) * self.bandwidth <= len).then_some(len)
    }

    /// One forward-Euler step in one parallel pass: Laplacian, reaction
    /// (capped at the remaining reactant), losses, update and check.
    pub(super) fn fused_step(&mut self, dt: f64) -> Result<()> {
        let n = self.len();
        let mut next = std::mem::take(&mut self.t_next);
        next.resize(n, 0.0);
        let (offsets, indices) = (self.ops.neighbours.offsets(), self.ops.neighbours.indices());
        let mut conv = std::mem::take(&mut self.a);
        let w = &self.ops.weights;
        let t = &self.t;
        let me = &*self;
        let parts: Vec<(f64, f64, Option<usize>)> = next
            .par_chunks_mut(ROWS)
            .zip(conv.par_chunks_mut(ROWS))
            .enumerate()
            .map(|(c, (out, a))| {
                let first = c * ROWS;
                let (mut released, mut lost, mut bad) = (0.0, 0.0, None);
                for (k, (o, ak)) in out.iter_mut().zip(a.iter_mut()).enumerate() {
                    let i = first + k;
                    let ti = t[i];
                    if me.fixed[i] {
                        *o = ti;
                        continue;
                    }
                    let (s, e) = (offsets[i], offsets[i + 1]);
                    let mut q = row(&indices[s..e], &w[s..e], t, 0);
                    let mut da = 0.0;
                    if let Some(r) = me.reaction {
                        let left = 1.0 - *ak;
                        if left > 0.0 && ti > 0.0 {
                            let rate = r.k0
                                * left.powf(r.order)
                                * (-r.activation / (GAS_CONSTANT * ti)).exp();
                            da = rate.min(left / dt);
                            let heat = me.rho[i] * r.heat * da;
                            q += heat;
                            released += heat * me.measure[i];
                        }
                    }
                    if me.area[i] > 0.0 {
                        let amb = me.ambient;
                        let sink = me.area[i]
                            * (me.h_conv[i] * (ti - amb)
                                + me.emissivity[i] * STEFAN_BOLTZMANN * (ti.powi(4) - amb.powi(4)));
                        q -= sink;
                        lost += sink * me.measure[i];
                    }
                    *o = ti + dt * (q * me.inv_cap[i]);
                    *ak = (*ak + dt * da).min(1.0);
                    if bad.is_none() && !valid(*o) {
                        bad = Some(i);
                    }
                }
                (released, lost, bad)
            })
            .collect();
        self.a = conv;
        let bad = parts.iter().find_map(|p| p.2);
        let (released, lost) = parts
            .iter()
            .fold((0.0, 0.0), |(r, l), p| (r + p.0, l + p.1));
        std::mem::swap(&mut self.t, &mut next);
        self.t_next = next;
        self.released += released * dt;
        self.lost += lost * dt;
        self.time += dt;
        self.steps += 1;
        match bad {
            Some(i) => Err(self.numerical(i)),
            None => Ok(()),
        }
    }

    /// `s` (2..=[`PASS`]) conduction-only forward-Euler steps in one pass over
    /// the stencils, in blocks of `len` rows from [`Self::pass_blocks`] (see
    /// the module notes). Bit-for-bit the result of `s` [`Self::fused_step`]s.
    fn fused_pass(&mut self, dt: f64, s: usize, len: usize) -> Result<()> {
        let n = self.len();
        let reach = (s - 1) * self.bandwidth;
        let mut next = std::mem::take(&mut self.t_next);
        next.resize(n, 0.0);
        let mut halo = std::mem::take(&mut self.halo);
        let blocks = n.div_ceil(len);
        // each block's intermediate steps cover its rows and (s - 1) bandwidths either side
        let spans: Vec<Span> = (0..blocks)
            .map(|b| {
                let (lo, hi) = (b * len, ((b + 1) * len).min(n));
                Span {
                    lo,
                    hi,
                    elo: lo.saturating_sub(reach),
                    ehi: (hi + reach).min(n),
                }
            })
            .collect();
        let total: usize = spans.iter().map(|sp| (s - 1) * (sp.ehi - sp.elo)).sum();
        halo.resize(total, 0.0);
        let mut mids = Vec::with_capacity(blocks);
        let mut rest = &mut halo[..];
        for sp in &spans {
            let (head, tail) = rest.split_at_mut((s - 1) * (sp.ehi - sp.elo));
            mids.push(head);
            rest = tail;
        }
        let groups = self.groups.get_or_insert_with(|| {
            Groups::build(
                self.ops.neighbours.offsets(),
                self.ops.neighbours.indices(),
                &self.ops.weights,
                &self.fixed,
            )
        });
        let pass = Pass::new(
            self.ops.neighbours.offsets(),
            self.ops.neighbours.indices(),
            &self.ops.weights,
            groups,
            &self.fixed,
            &self.inv_cap,
            dt,
            self.bandwidth,
            s,
        );
        let t = &self.t;
        let ok = next
            .par_chunks_mut(len)
            .zip(mids)
            .zip(&spans)
            .map(|((out, mid), sp)| pass.run(t, out, mid, sp))
            .collect::<Vec<bool>>();
        self.halo = halo;
        if !ok.iter().all(|&b| b) {
            // redo one step at a time from the untouched state, to report
            // the first failing step and particle exactly
            self.t_next = next;
            for _ in 0..s {
                self.fused_step(dt)?;
            }
            return Ok(());
        }
        std::mem::swap(&mut self.t, &mut next);
        self.t_next = next;
        for _ in 0..s {
            self.time += dt; // added step by step: the same time as s single steps
        }
        self.steps += s as u64;
        Ok(())
    }

    /// The error for a non-finite or non-positive temperature at particle i.
    pub(super) fn numerical(&self, i: usize) -> CoreError {
        CoreError::Numerical {
            step: self.steps,
            time: self.time,
            particle: self.input_index(i),
            field: "temperature".into(),
            value: self.t[i],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Offsets of a shaped pattern's rows (nine: two quads and a tail).
    const SHAPE: [i64; 9] = [-7, -5, -2, -1, 0, 1, 2, 6, 7];

    /// A banded pattern, weights, a few fixed rows and per-row capacities,
    /// all from a fixed-seed LCG. Row i's neighbours lie in i-7..=i+7:
    /// random ones (so rows have 8-15 entries and tails of every length) or,
    /// `shaped`, those at [`SHAPE`]'s offsets, but for the rows of every
    /// fifth group of four, which skip some at random (so most groups are
    /// shared, the others not, and the rows near the ends are cut short).
    #[allow(clippy::type_complexity)]
    fn banded(
        n: usize,
        shaped: bool,
    ) -> (
        Vec<usize>,
        Vec<u32>,
        Vec<f64>,
        Vec<bool>,
        Vec<f64>,
        Vec<f64>,
    ) {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            seed = seed
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut offsets, mut idx, mut w) = (vec![0usize], vec![], vec![]);
        for i in 0..n {
            for j in i.saturating_sub(7)..(i + 8).min(n) {
                let at = SHAPE.contains(&(j as i64 - i as i64));
                let keep = if shaped && (i / 4) % 5 != 3 {
                    at
                } else {
                    next() < 0.6
                };
                if j == i || keep {
                    idx.push(j as u32);
                    w.push(if j == i { -1.0 } else { 0.2 * next() });
                }
            }
            offsets.push(idx.len());
        }
        let fixed = (0..n).map(|i| i % 97 == 0).collect();
        let inv_cap = (0..n).map(|_| 0.5 + next()).collect();
        let t = (0..n).map(|_| 300.0 + 100.0 * next()).collect();
        (offsets, idx, w, fixed, inv_cap, t)
    }

    /// One block's pass, on lanes `L`.
    fn pass_on<L: Lane<4>>(p: &Pass, t: &[f64], sp: &Span) -> (Vec<f64>, bool) {
        let mut out = vec![0.0; sp.hi - sp.lo];
        let mut mid = vec![0.0; (p.steps - 1) * (sp.ehi - sp.elo)];
        let ok = p.block::<L>(t, &mut out, &mut mid, sp);
        (out, ok)
    }

    #[test]
    fn every_block_of_a_pass_has_the_bits_of_single_steps_on_both_lane_paths() {
        // random rows, and shaped ones over three build blocks of groups
        for (n, shaped) in [(3000, false), (9001, true)] {
            check_passes(n, shaped);
        }
    }

    fn check_passes(n: usize, shaped: bool) {
        let (offsets, indices, w, fixed, inv_cap, t0) = banded(n, shaped);
        let bw = crate::sparse::bandwidth(&offsets, &indices);
        assert_eq!(bw, 7);
        let groups = Groups::build(&offsets, &indices, &w, &fixed);
        let shared = (0..groups.len())
            .filter(|&g| !groups.entries(g).is_empty())
            .count();
        if shaped {
            assert!(shared > n / 6, "{shared} shared groups of {}", n / 4);
        }
        let dt = 0.3;
        // s single steps with the scalar row, as fused_step does them
        let single = |s: usize| {
            let mut t = t0.clone();
            for _ in 0..s {
                t = (0..n)
                    .map(|i| {
                        let (a, b) = (offsets[i], offsets[i + 1]);
                        if fixed[i] {
                            t[i]
                        } else {
                            t[i] + dt * (row(&indices[a..b], &w[a..b], &t, 0) * inv_cap[i])
                        }
                    })
                    .collect();
            }
            t
        };
        for s in 2..=PASS {
            let want = single(s);
            let pass = Pass::new(&offsets, &indices, &w, &groups, &fixed, &inv_cap, dt, bw, s);
            let reach = (s - 1) * bw;
            // the first, an inner and the last block of about five (their
            // ends off the groups' four), and the whole cloud
            let (fifth, last) = (n / 5, 4 * n / 5 - 2);
            for (lo, hi) in [
                (0, fifth + 1),
                (2 * fifth + 3, 3 * fifth + 1),
                (last, n),
                (0, n),
            ] {
                let sp = Span {
                    lo,
                    hi,
                    elo: lo.saturating_sub(reach),
                    ehi: (hi + reach).min(n),
                };
                let (out, ok) = pass_on::<Portable<4>>(&pass, &t0, &sp);
                assert!(ok);
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(&out),
                    bits(&want[lo..hi]),
                    "portable, s = {s}, rows {lo}..{hi}"
                );
                #[cfg(target_arch = "x86_64")]
                if std::is_x86_feature_detected!("avx2") {
                    // SAFETY: AVX2 checked just above
                    let (out, ok) = unsafe {
                        let mut out = vec![0.0; hi - lo];
                        let mut mid = vec![0.0; (s - 1) * (sp.ehi - sp.elo)];
                        let ok = pass.run_avx2(&t0, &mut out, &mut mid, &sp);
                        (out, ok)
                    };
                    assert!(ok);
                    assert_eq!(
                        bits(&out),
                        bits(&want[lo..hi]),
                        "avx2, s = {s}, rows {lo}..{hi}"
                    );
                }
            }
        }
        // a step that makes a row invalid is flagged (here: an enormous dt)
        let pass = Pass::new(
            &offsets, &indices, &w, &groups, &fixed, &inv_cap, 1e3, bw, 3,
        );
        let sp = Span {
            lo: 0,
            hi: n,
            elo: 0,
            ehi: n,
        };
        assert!(!pass_on::<Portable<4>>(&pass, &t0, &sp).1);
    }
}
