//! Conduction operators for the heat balance: `q_i = sum_j C_ij T_j` (W/m^3),
//! the discrete `div(k grad T)` (planar) or `(1/r) div(r k grad T)` (axisymmetric).
//!
//! * [`ConductionForm::Positive`] (the default): the M-matrix Laplacian
//!   stencils of [`crate::positive`] with pair conductivities `k_ij` (harmonic
//!   mean): `q_i = sum_j w_ij k_ij (T_j - T_i)`. No growing mode for any h/dx,
//!   cloud, boundary or the axis; exact for quadratics where the moment
//!   conditions are feasible; not exactly conservative.
//! * [`ConductionForm::Quartic`]: the fourth-order stencils of
//!   [`crate::quartic`] (exact for quartics; an M-matrix row where a particle's
//!   fit is not accepted) in the same pair-conductivity form, so fourth order
//!   only where the conductivity is uniform. Not an M-matrix: the heat
//!   solver's stability check proves or refuses it.
//! * [`ConductionForm::Msph`]: the paper's direct form, `k_i` times the MSPH
//!   Laplacian (second derivatives of the 6x6 system). Reproduces quadratics
//!   exactly, but as a time-stepping operator it can have growing modes
//!   (lattices with some h/dx, one-sided boundary stencils, the axis).
//! * [`ConductionForm::Brookshaw`]: the Brookshaw / Cleary-Monaghan form
//!   `C_ij = 4 k_i k_j / (k_i + k_j) V_j F_ij` (j != i), `C_ii = -sum_j C_ij`,
//!   with `F_ij = -(x_ij . grad W_ij) / |x_ij|^2 >= 0` and the harmonic mean of
//!   the conductivities across material jumps; each pair weight is renormalised
//!   by `min(s_i, s_j)`, `s_i = 2D / sum_j g_ij |x_ij|^2`, so that the operator
//!   is exact for `|x - x_i|^2` at interior particles of a lattice (the raw
//!   form's kernel sums are off by a few percent at h = 1.2 dx). Off-diagonals are >= 0 and rows
//!   sum to zero, so it is an M-matrix: no growing modes for any h/dx, and
//!   forward Euler is stable for `dt <= min_i rho_i c_i / |C_ii|` (monotone, a
//!   discrete maximum principle). Second order on regular lattices; not
//!   consistent on disordered clouds. In the axisymmetric geometry the pair
//!   weight carries `(r_i + r_j) / (2 r_i)` (the conservative form of
//!   `(1/r) d/dr (r k dT/dr)`), so `sum_i r_i V_i q_i = 0`: conduction
//!   conserves energy exactly when the neighbour relation is symmetric (one h).
//!   It needs r > 0 (no particles on the axis).

use crate::cloud::Cloud;
use crate::error::{CoreError, Result};
use crate::kernel::Kernel;
use crate::neighbours::NeighbourList;
use crate::operators::{Geometry, LaplacianForm, StencilOptions, Stencils};

/// Which discrete conduction operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConductionForm {
    /// the stable default: M-matrix Laplacian stencils ([`crate::positive`])
    /// with harmonic-mean pair conductivities
    Positive,
    /// fourth order ([`crate::quartic`]) with the default's pair conductivities
    Quartic,
    Msph,
    Brookshaw,
}

impl ConductionForm {
    /// Parse the Python-facing name.
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "default" | "positive" => Ok(Self::Positive),
            "quartic" => Ok(Self::Quartic),
            "msph" => Ok(Self::Msph),
            "brookshaw" => Ok(Self::Brookshaw),
            other => Err(CoreError::input(
                "laplacian",
                format!(
                    "unknown conduction operator {other:?}; expected \"default\", \"quartic\", \
                     \"brookshaw\" or \"msph\""
                ),
            )),
        }
    }
}

/// An assembled conduction operator.
#[derive(Debug, Clone)]
pub struct Conduction {
    pub neighbours: NeighbourList,
    /// particle volumes used (m^D)
    pub volumes: Vec<f64>,
    /// C_ij per neighbour, W/(m^3 K)
    pub weights: Vec<f64>,
}

impl Conduction {
    /// Assemble. `conductivity` has one value per particle (W/(m K)).
    /// `skip` (N flags, or `None`): rows no one reads (Dirichlet particles),
    /// left zero by the MSPH and default forms, whose per-row solves are
    /// the build's cost ([`Stencils::build_rows`]); Brookshaw rows are cheap
    /// and always built (a free row reads its neighbours' scale factors).
    pub fn build(
        form: ConductionForm,
        points: &[f64],
        dim: usize,
        h: &[f64],
        conductivity: &[f64],
        options: StencilOptions,
        skip: Option<&[bool]>,
    ) -> Result<Self> {
        match form {
            ConductionForm::Msph | ConductionForm::Positive | ConductionForm::Quartic => {
                let msph = form == ConductionForm::Msph;
                let opts = StencilOptions {
                    order: if msph { 2 } else { options.order },
                    laplacian: true,
                    derivatives: false,
                    laplacian_form: match form {
                        ConductionForm::Msph => LaplacianForm::Msph,
                        ConductionForm::Quartic => LaplacianForm::Quartic,
                        _ => LaplacianForm::Positive,
                    },
                    ..options
                };
                let st = Stencils::build_rows(points, dim, h, None, opts, skip)?;
                let mut weights = st.laplacian;
                let (off, idx) = (st.neighbours.offsets(), st.neighbours.indices());
                // row by row, in parallel (each row alone: the same bits)
                crate::sparse::for_each_row(off, &mut weights, |i, row| {
                    if msph {
                        // k_i times the MSPH Laplacian
                        for w in row {
                            *w *= conductivity[i];
                        }
                        return;
                    }
                    // sum_j w_ij k_ij (T_j - T_i), k_ij the harmonic mean
                    let mut diag = 0.0;
                    let mut diag_slot = 0;
                    for (k, &j) in idx[off[i]..off[i + 1]].iter().enumerate() {
                        let j = j as usize;
                        if j == i {
                            diag_slot = k;
                            continue;
                        }
                        let kij = 2.0 * conductivity[i] * conductivity[j]
                            / (conductivity[i] + conductivity[j]).max(f64::MIN_POSITIVE);
                        row[k] *= kij;
                        diag -= row[k];
                    }
                    if let Some(w) = row.get_mut(diag_slot) {
                        *w = diag; // (every row holds its own particle)
                    }
                });
                Ok(Self {
                    neighbours: st.neighbours,
                    volumes: st.volumes,
                    weights,
                })
            }
            ConductionForm::Brookshaw => match dim {
                1 => Self::brookshaw::<1>(points, h, conductivity, options),
                2 => Self::brookshaw::<2>(points, h, conductivity, options),
                3 => Self::brookshaw::<3>(points, h, conductivity, options),
                d => Err(CoreError::input(
                    "points",
                    format!("dimension must be 1, 2 or 3, got {d}"),
                )),
            },
        }
    }

    fn brookshaw<const D: usize>(
        points: &[f64],
        h: &[f64],
        k: &[f64],
        options: StencilOptions,
    ) -> Result<Self> {
        let cloud = Cloud::<D>::from_flat(points, h)?;
        let axi = options.geometry == Geometry::Axisymmetric;
        if axi {
            if D != 2 {
                return Err(CoreError::input(
                    "geometry",
                    "axisymmetric geometry needs 2D points (r, z)",
                ));
            }
            if let Some(i) = cloud.points.iter().position(|p| !(p[0] > 0.0)) {
                return Err(CoreError::input(
                    format!("points[{i}, 0]"),
                    format!(
                        "r = {}: the conservative axisymmetric conduction operator needs r > 0 \
                         (keep particles off the axis)",
                        cloud.points[i][0]
                    ),
                ));
            }
        }
        let kernel = Kernel::new(options.kernel, D)?;
        let nbrs = cloud.neighbours()?;
        let volumes = cloud.estimate_volumes(&kernel, &nbrs);
        // pass 1: geometric pair weights g_ij = 2 V_j F_ij and each row's
        // second moment, which should be 2D for an exact Laplacian of |x|^2
        let mut geo = vec![0.0; nbrs.nnz()];
        let mut scale = vec![1.0; cloud.len()];
        for i in 0..cloud.len() {
            let (s, e) = (nbrs.offsets()[i], nbrs.offsets()[i + 1]);
            let xi = cloud.points[i];
            let mut moment = 0.0;
            for (slot, &j) in (s..e).zip(&nbrs.indices()[s..e]) {
                let j = j as usize;
                let hij = 0.5 * (cloud.h[i] + cloud.h[j]);
                let xj = cloud.points[j];
                let mut d2 = 0.0;
                for a in 0..D {
                    d2 += (xj[a] - xi[a]).powi(2);
                }
                if j == i || d2 == 0.0 {
                    continue; // coincident points exchange nothing
                }
                // F = -(x_ij . grad W) / |x_ij|^2 = -g(q) sigma / h^(D+2) >= 0
                let (_, g, _) = kernel.radial_q2(d2 / (hij * hij));
                let f = -g * kernel.sigma() / hij.powi(D as i32 + 2);
                geo[slot] = 2.0 * volumes[j] * f;
                moment += geo[slot] * d2;
            }
            if moment > 0.0 {
                scale[i] = 2.0 * D as f64 / moment;
            }
        }
        // pass 2: symmetric renormalisation min(s_i, s_j) (so interior rows next
        // to a one-sided boundary row, whose s is larger, stay exact), harmonic-mean
        // conductivity, axisymmetric factor; the diagonal closes each row
        let mut weights = vec![0.0; nbrs.nnz()];
        for i in 0..cloud.len() {
            let (s, e) = (nbrs.offsets()[i], nbrs.offsets()[i + 1]);
            let xi = cloud.points[i];
            let mut diag = 0.0;
            let mut diag_slot = None;
            for (slot, &j) in (s..e).zip(&nbrs.indices()[s..e]) {
                let j = j as usize;
                if j == i {
                    diag_slot = Some(slot);
                    continue;
                }
                let kij = 2.0 * k[i] * k[j] / (k[i] + k[j]).max(f64::MIN_POSITIVE);
                let mut c = kij * geo[slot] * scale[i].min(scale[j]);
                if axi {
                    c *= 0.5 * (xi[0] + cloud.points[j][0]) / xi[0];
                }
                weights[slot] = c;
                diag -= c;
            }
            if let Some(slot) = diag_slot {
                weights[slot] = diag;
            }
        }
        Ok(Self {
            neighbours: nbrs,
            volumes,
            weights,
        })
    }
}
