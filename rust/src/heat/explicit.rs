//! Fused explicit (forward-Euler) steps of the heat balance.
//!
//! One pass per step does what the staged step did in four (Laplacian apply,
//! source and loss terms, update, finiteness check), in parallel over fixed
//! blocks of rows. When the scene has only conduction (no reaction, no surface
//! losses) and the neighbour pattern is banded (every neighbour index within
//! `bandwidth` of its row, as on a lattice or a cloud sorted by cells), two
//! steps are fused: each block streams its rows once, computing step n+1 for
//! row i and then step n+2 for row i - bandwidth, whose stencil row (and the
//! step-(n+1) values it reads) are still in cache. The weights are then read
//! once per two steps, which halves the memory traffic of the step.
//!
//! Every row's value is computed by the same arithmetic in the same order
//! whatever the blocking or the thread count, so results are bit-for-bit
//! identical for any number of threads, and the two-step kernel gives the same
//! bits as two single steps. The released and lost heat are summed per block of
//! [`ROWS`] rows and the block sums added in block order (no atomics).

use rayon::prelude::*;

use super::{HeatSolver, Integrator, STEFAN_BOLTZMANN};
use crate::error::{CoreError, Result};
use crate::rheology::GAS_CONSTANT;

/// Rows per parallel block of the single fused step (fixed: it sets the order
/// of the released/lost partial sums, not the thread count).
const ROWS: usize = 4096;

/// One row's Laplacian `sum_j w_ij t_j`, four accumulators combined in a fixed
/// order (the same arithmetic as [`crate::sparse::apply`]); `t` holds the
/// values of rows `base..base + t.len()`.
///
/// The caller guarantees every index is in that range: a [`NeighbourList`]
/// only holds indices below its length, and the two-step halos extend
/// `bandwidth` rows either side of their block, the largest |j - i| of the
/// (immutable) pattern, measured when the solver was built.
///
/// [`NeighbourList`]: crate::neighbours::NeighbourList
#[inline(always)]
fn row(idx: &[u32], w: &[f64], t: &[f64], base: usize) -> f64 {
    debug_assert!(idx
        .iter()
        .all(|&j| j as usize >= base && (j as usize) < base + t.len()));
    let at = |j: u32| -> f64 {
        // SAFETY: base <= j < base + t.len() (see above)
        unsafe { *t.get_unchecked(j as usize - base) }
    };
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

/// A temperature a step may produce: finite and positive (K).
#[inline(always)]
fn valid(t: f64) -> bool {
    t.is_finite() && t > 0.0
}

impl HeatSolver {
    /// `steps` steps of `dt` seconds with `integrator`: forward Euler takes the
    /// fused path (two steps per pass where the scene allows it); the other
    /// integrators step one at a time through [`HeatSolver::step_with`].
    pub fn advance(&mut self, integrator: Integrator, dt: f64, steps: u64) -> Result<()> {
        if integrator != Integrator::ForwardEuler {
            for _ in 0..steps {
                self.step_with(integrator, dt)?;
            }
            return Ok(());
        }
        let mut left = steps;
        while left > 0 {
            if left >= 2 && self.two_step_blocks().is_some() {
                self.fused_pair(dt)?;
                left -= 2;
            } else {
                self.fused_step(dt)?;
                left -= 1;
            }
        }
        Ok(())
    }

    /// True when a step only conducts heat (no source, no losses): the case
    /// the two-step kernel handles.
    fn conduction_only(&self) -> bool {
        self.reaction.is_none() && self.area.iter().all(|a| *a == 0.0)
    }

    /// Block length for the two-step kernel, or None when it does not pay:
    /// not conduction-only, or the pattern's bandwidth is so wide that the
    /// halo each block recomputes (2 bandwidth rows) would exceed 1/8 of it.
    fn two_step_blocks(&self) -> Option<usize> {
        if !self.conduction_only() {
            return None;
        }
        let n = self.len();
        let blocks = rayon::current_num_threads().max(1);
        let len = n.div_ceil(blocks);
        (blocks == 1 || 16 * self.bandwidth <= len).then_some(len)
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

    /// Two conduction-only forward-Euler steps in one pass over the stencils
    /// (see the module notes). Bit-for-bit the result of two [`Self::fused_step`]s.
    fn fused_pair(&mut self, dt: f64) -> Result<()> {
        let n = self.len();
        let Some(len) = self.two_step_blocks() else {
            self.fused_step(dt)?;
            return self.fused_step(dt);
        };
        let bw = self.bandwidth;
        let mut next = std::mem::take(&mut self.t_next);
        next.resize(n, 0.0);
        let mut halo = std::mem::take(&mut self.halo);
        let blocks = n.div_ceil(len);
        // each block's step-(n+1) buffer covers its rows and bw rows either side
        let spans: Vec<(usize, usize, usize, usize)> = (0..blocks)
            .map(|b| {
                let (lo, hi) = (b * len, ((b + 1) * len).min(n));
                (lo, hi, lo.saturating_sub(bw), (hi + bw).min(n))
            })
            .collect();
        let total: usize = spans.iter().map(|s| s.3 - s.2).sum();
        halo.resize(total, 0.0);
        let mut halos = Vec::with_capacity(blocks);
        let mut rest = &mut halo[..];
        for s in &spans {
            let (head, tail) = rest.split_at_mut(s.3 - s.2);
            halos.push(head);
            rest = tail;
        }
        let (offsets, indices) = (self.ops.neighbours.offsets(), self.ops.neighbours.indices());
        let (w, t, fixed, inv_cap) = (&self.ops.weights, &self.t, &self.fixed, &self.inv_cap);
        let step = |src: &[f64], base: usize, i: usize| -> f64 {
            let ti = src[i - base];
            if fixed[i] {
                return ti;
            }
            let (s, e) = (offsets[i], offsets[i + 1]);
            ti + dt * (row(&indices[s..e], &w[s..e], src, base) * inv_cap[i])
        };
        let bad: Vec<Option<usize>> = next
            .par_chunks_mut(len)
            .zip(halos)
            .zip(&spans)
            .map(|((out, mid), &(lo, hi, elo, ehi))| {
                let mut bad = None;
                let mut bad2 = None;
                let mut second = |k: usize, mid: &[f64]| {
                    let v = step(mid, elo, k);
                    out[k - lo] = v;
                    if bad2.is_none() && !valid(v) {
                        bad2 = Some(k);
                    }
                };
                for i in elo..ehi {
                    let v = step(t, 0, i);
                    mid[i - elo] = v;
                    // step n+1 must be valid too (each block checks its own rows)
                    if bad.is_none() && (lo..hi).contains(&i) && !valid(v) {
                        bad = Some(i);
                    }
                    // row i - bw reads step n+1 up to row i: all computed
                    if i >= lo + bw && i - bw < hi {
                        second(i - bw, mid);
                    }
                }
                for k in (lo.max(ehi.saturating_sub(bw)))..hi {
                    second(k, mid);
                }
                bad.or(bad2)
            })
            .collect();
        self.halo = halo;
        if bad.iter().any(Option::is_some) {
            // redo one step at a time from the untouched state, to report
            // the first failing step and particle exactly
            self.t_next = next;
            self.fused_step(dt)?;
            return self.fused_step(dt);
        }
        std::mem::swap(&mut self.t, &mut next);
        self.t_next = next;
        self.time += dt;
        self.time += dt;
        self.steps += 2;
        Ok(())
    }

    /// The error for a non-finite or non-positive temperature at particle i.
    pub(super) fn numerical(&self, i: usize) -> CoreError {
        CoreError::Numerical {
            step: self.steps,
            time: self.time,
            particle: i,
            field: "temperature".into(),
            value: self.t[i],
        }
    }
}

/// The largest |j - i| over a CSR pattern (its bandwidth).
pub(super) fn bandwidth(offsets: &[usize], indices: &[u32]) -> usize {
    let mut bw = 0usize;
    for i in 0..offsets.len().saturating_sub(1) {
        for &j in &indices[offsets[i]..offsets[i + 1]] {
            bw = bw.max((j as usize).abs_diff(i));
        }
    }
    bw
}
