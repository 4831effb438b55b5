"""A vectorised NumPy/SciPy implementation of the same MSPH operator and
explicit step, kept as the benchmarks' baseline (not used by the solver).

The stencil assembly mirrors the core: neighbours within 2h (SciPy cKDTree),
dimensionless offsets, revised-Gaussian test functions, the 6x6 system of
equation (4) per particle (batched ``numpy.linalg.solve``), and the
Laplacian row ``w_xx + w_yy``; the step is ``T += dt * alpha * (L @ T)`` with
a SciPy CSR matrix.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["msph_laplacian", "step"]

E4 = float(np.exp(-4.0))


def msph_laplacian(points: npt.NDArray[np.float64], h: float, geometry: str = "planar") -> Any:
    """The MSPH Laplacian as a SciPy CSR matrix (volumes 1 / sum W): planar
    ``f_xx + f_yy``, or axisymmetric (x = r, y = z) ``f_rr + f_r / r + f_zz``,
    ``2 f_rr + f_zz`` on the axis (r <= 1e-9 h), as the core compiles it."""
    import scipy.sparse as sp  # type: ignore[import-untyped]
    from scipy.spatial import cKDTree  # type: ignore[import-untyped]

    n = points.shape[0]
    tree = cKDTree(points)
    pairs = tree.query_pairs(2.0 * h, output_type="ndarray")
    rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
    order = np.lexsort((cols, rows))
    rows, cols = rows[order], cols[order]
    s = (points[cols] - points[rows]) / h
    q2 = (s**2).sum(axis=1)
    e = np.exp(-q2)
    f, g, c = e - E4, -2.0 * e, 4.0 * e
    vol = 1.0 / np.bincount(rows, weights=f, minlength=n)  # h^2 sigma cancel in B and L
    v = vol[cols]
    sx, sy = s[:, 0], s[:, 1]
    psi = np.stack([f, g * sx, g * sy, g + c * sx * sx, g + c * sy * sy, c * sx * sy], axis=1) * v[:, None]
    phi = np.stack([np.ones_like(sx), sx, sy, 0.5 * sx * sx, 0.5 * sy * sy, sx * sy], axis=1)
    b = np.zeros((n, 6, 6))
    np.add.at(b, rows, psi[:, :, None] * phi[:, None, :])
    rhs = np.zeros((n, 6, 3))
    rhs[:, 3, 0] = 1.0
    rhs[:, 4, 1] = 1.0
    rhs[:, 1, 2] = 1.0
    # rows xx, yy and x of B^-1: solve B^T y = e_xx, e_yy, e_x
    y = np.linalg.solve(np.transpose(b, (0, 2, 1)), rhs)
    c_lap = (y[:, :, 0] + y[:, :, 1]) / h**2
    if geometry == "axisymmetric":
        r = points[:, 0]
        axis = r <= 1e-9 * h
        c_lap = np.where(
            axis[:, None],
            c_lap + y[:, :, 0] / h**2,
            c_lap + y[:, :, 2] / (h * np.where(axis, 1.0, r))[:, None],
        )
    elif geometry != "planar":
        raise ValueError(f"geometry: {geometry!r} is not 'planar' or 'axisymmetric'")
    w = np.einsum("pk,pk->p", psi, c_lap[rows])
    return sp.csr_matrix((w, (rows, cols)), shape=(n, n))


def step(lap: Any, t: npt.NDArray[np.float64], dt: float, alpha: float = 1.0) -> npt.NDArray[np.float64]:
    """One explicit step T + dt alpha L T."""
    return np.asarray(t + dt * alpha * (lap @ t))
