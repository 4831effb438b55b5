"""Exact solutions to check runs against.

:func:`settling_exact` integrates dR/dt = k(t) (omega^2 R + g) in closed form
for each particle of a scene with a prescribed temperature history:
``R(t) = e^A(t) [R0 + g int_0^t k e^-A ds]``, ``A = omega^2 int_0^t k ds``,
with k(t) = d^2 (rho_o - rho_m) / (18 eta(T(t))) set to 0 once the material
is below its solidus, and R clipped at the pellet bottom. The integrals are
taken by the trapezoidal rule on a fine grid, independently of the solver.
"""

from __future__ import annotations

import math
import time

import numpy as np
import numpy.typing as npt
import polars as pl

from shsph.errors import InputError
from shsph.scene import PrescribedTemperature, Scene

__all__ = ["bessel", "observed_order", "quadratic", "settling", "settling_exact", "sin_sin"]


def _cumtrapz(y: npt.NDArray[np.float64], x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(x))
    return out


def settling_exact(scene: Scene, times: npt.ArrayLike, samples: int = 400_001) -> pl.DataFrame:
    """Exact r(t) of every moving particle at ``times``: columns time, particle, r_exact."""
    if not isinstance(scene.temperature, PrescribedTemperature):
        raise InputError("temperature: the exact settling solution needs a prescribed history", "temperature")
    t_out = np.asarray(times, dtype=np.float64)
    grid = np.union1d(np.linspace(0.0, scene.t_end, samples), t_out)
    temp = np.interp(grid, scene.temperature.time, scene.temperature.temperature)
    omega2 = scene.spin.omega**2
    g = scene.gravity
    rows = []
    for i, p in enumerate(scene.particles):
        mat = scene.materials[p.material]
        if mat.viscosity is None:
            continue
        # once below the solidus, arrested for good
        solid = np.maximum.accumulate(temp < mat.solidus)
        k = np.where(
            solid,
            0.0,
            p.diameter**2 * (mat.rho_particle - mat.rho_melt) / (18 * mat.viscosity(temp)),
        )
        a = omega2 * _cumtrapz(k, grid)
        r = np.exp(a) * (p.r + g * _cumtrapz(k * np.exp(-a), grid))
        r = np.minimum(r, scene.pellet.r_outer)
        # stays at the wall once reached
        hit = np.maximum.accumulate(r >= scene.pellet.r_outer)
        r = np.where(hit, scene.pellet.r_outer, r)
        rows.append(pl.DataFrame({"time": t_out, "particle": i, "r_exact": np.interp(t_out, grid, r)}))
    return pl.concat(rows)


J01 = 2.404825557695773  # first zero of J0


def _j0(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Bessel J0 by its power series (|x| <= 3 here: 30 terms reach round-off)."""
    term = np.ones_like(x)
    total = term.copy()
    for k in range(1, 30):
        term = term * -((x / 2) ** 2) / (k * k)
        total += term
    return total


def _decay_case(
    case: str,
    resolutions: tuple[int, ...],
    laplacian: str,
    integrator: str,
    dt: float | str | None,
    t_end: float,
    h_ratio: float | None,
) -> pl.DataFrame:
    from shsph.heat import HeatProblem, lattice

    quartic = laplacian == "quartic"
    ratio = h_ratio if h_ratio is not None else (1.6 if quartic else 1.2)

    rows = []
    for n in resolutions:
        dx = 1.0 / n
        pts = lattice(0.0, 1.0, 0.0, 1.0, dx)
        x, y = pts[:, 0], pts[:, 1]
        edge = 0.5 * dx
        if case == "bessel":
            # T = J0(j01 r) sin(pi z) exp(-(j01^2 + pi^2) t); Dirichlet at r = 1, z = 0, 1;
            # the axis r = 0 is part of the domain
            shape = _j0(J01 * x) * np.sin(np.pi * y)
            rate = J01**2 + np.pi**2
            fixed = (x > 1 - edge) | (y < edge) | (y > 1 - edge)
            geometry = "axisymmetric"
        else:
            shape = np.sin(np.pi * x) * np.sin(np.pi * y)
            rate = 2 * np.pi**2
            fixed = (x < edge) | (x > 1 - edge) | (y < edge) | (y > 1 - edge)
            geometry = "planar"
        initial = np.where(fixed, 0.0, shape) + 1.0  # offset: temperatures stay > 0 (K)
        problem = HeatProblem(
            pts, ratio * dx, 1.0, 1.0, 1.0, initial, fixed=fixed, geometry=geometry,
            laplacian=laplacian,
        )  # fmt: skip
        explicit = integrator in ("forward_euler", "ssp_rk3")
        implicit_dt = 0.5 * dx * dx if quartic else 0.25 * dx
        step: float | str = dt if dt is not None else ("auto" if explicit else implicit_dt)
        t0 = time.perf_counter()
        temp, steps, used = problem.solve(t_end, step, integrator)
        wall = time.perf_counter() - t0
        exact = 1.0 + np.where(fixed, 0.0, shape) * math.exp(-rate * t_end)
        err = (temp - exact)[~fixed]
        rows.append(
            {
                "case": case, "laplacian": laplacian, "integrator": integrator, "resolution": n,
                "dx": dx, "dt": used, "steps": steps, "error_l2": float(np.sqrt(np.mean(err**2))),
                "error_max": float(np.abs(err).max()), "wall_time": wall,
            }
        )  # fmt: skip
    return pl.DataFrame(rows)


def bessel(
    resolutions: tuple[int, ...] = (10, 20, 40),
    laplacian: str = "default",
    integrator: str = "crank_nicolson",
    dt: float | str | None = None,
    t_end: float = 0.05,
    h_ratio: float | None = None,
) -> pl.DataFrame:
    """Bessel decay in a finite cylinder (axisymmetric, Dirichlet, axis included):
    T = 1 + J0(j01 r) sin(pi z) exp(-(j01^2 + pi^2) t) on [0, 1]^2 with
    unit diffusivity, error at ``t_end`` per resolution (cells per unit length).
    ``dt=None``: 0.9 of the stable step for explicit integrators; for implicit
    ones 0.25 dx, or 0.5 dx^2 with ``laplacian="quartic"`` (second order in
    time against fourth in space). ``h_ratio=None``: h = 1.2 dx, or 1.6 dx with
    the quartic form (its fits need the wider support). Columns: case,
    laplacian, integrator, resolution, dx, dt, steps, error_l2, error_max,
    wall_time."""
    return _decay_case("bessel", resolutions, laplacian, integrator, dt, t_end, h_ratio)


def sin_sin(
    resolutions: tuple[int, ...] = (10, 20, 40),
    laplacian: str = "default",
    integrator: str = "crank_nicolson",
    dt: float | str | None = None,
    t_end: float = 0.05,
    h_ratio: float | None = None,
) -> pl.DataFrame:
    """sin-sin decay on the unit square (planar, Dirichlet):
    T = 1 + sin(pi x) sin(pi y) exp(-2 pi^2 t). Same columns as :func:`bessel`."""
    return _decay_case("sin_sin", resolutions, laplacian, integrator, dt, t_end, h_ratio)


def observed_order(frame: pl.DataFrame, column: str = "error_l2") -> float:
    """Least-squares slope of log(error) against log(dx)."""
    return float(np.polyfit(np.log(frame["dx"].to_numpy()), np.log(frame[column].to_numpy()), 1)[0])


def settling(
    dts: tuple[float, ...] = (1e-4, 1e-5, 1e-6),
    integrators: tuple[str, ...] = ("forward_euler", "exponential"),
    varying: bool = True,
    t_end: float = 0.2,
) -> pl.DataFrame:
    """Centrifugal settling against its exact solution, per integrator and dt.

    ``varying=False``: a constant temperature (constant viscosity), where the
    exponential integrator is exact; ``True``: the paper scene's
    constructed history (time-varying viscosity), compared with
    :func:`settling_exact`. Alumina dp3 in a 30 mm pellet (no boundary
    contact). Columns: case, integrator, dt, steps, error_max (relative, of
    the displacement), wall_time."""
    from shsph import cases
    from shsph.run import run

    rows = []
    for integ in integrators:
        for dt in dts:
            overrides: dict[str, object] = {
                "integrator": integ, "dt": dt, "t_end": t_end, "output_interval": max(dt, 1e-3),
                "sizes": ["dp3"], "pellet_thickness": 0.03,
            }  # fmt: skip
            if not varying:
                overrides["temperature"] = PrescribedTemperature(
                    np.array([0.0, t_end]), np.array([2900.0, 2900.0])
                )
            scene = cases.centrifugal_thermite(**overrides)
            t0 = time.perf_counter()
            res = run(scene, progress=False)
            wall = time.perf_counter() - t0
            h = res.history.filter(pl.col("material") == "alumina", pl.col("time") > 0)
            ex = settling_exact(scene, h["time"].unique().sort().to_numpy())
            j = h.join(ex, on=["time", "particle"])
            err = ((j["r"] - j["r_exact"]).abs() / j["displacement"].abs()).max()
            rows.append(
                {
                    "case": "settling_varying" if varying else "settling_constant", "integrator": integ,
                    "dt": dt, "steps": scene.steps, "error_max": float(err), "wall_time": wall,  # type: ignore[arg-type]
                }
            )  # fmt: skip
    return pl.DataFrame(rows)


def quadratic(
    resolutions: tuple[int, ...] = (10, 20, 40), jitter: float = 0.3, seed: int = 0
) -> pl.DataFrame:
    """Quadratic reproduction of the MSPH derivatives and of both Laplacians on
    ``jitter``-disordered lattices of the unit square. Columns: resolution,
    particles, derivatives_error (max relative, all six, MSPH), msph_laplacian_error,
    default_laplacian_error (over particles whose moment conditions are
    feasible), feasible_fraction, wall_time."""
    from shsph.demo import jittered_lattice
    from shsph.operators import Operators

    rows = []
    for n in resolutions:
        pts, dx = jittered_lattice(n + 1, jitter, seed)
        x, y = pts[:, 0], pts[:, 1]
        f = 1 - 2 * x + 0.5 * y + 3 * x * x - 1.5 * y * y + 2.5 * x * y
        exact = {
            "f": f, "f_x": -2 + 6 * x + 2.5 * y, "f_y": 0.5 - 3 * y + 2.5 * x,
            "f_xx": np.full_like(x, 6.0), "f_yy": np.full_like(x, -3.0), "f_xy": np.full_like(x, 2.5),
        }  # fmt: skip
        t0 = time.perf_counter()
        msph = Operators(pts, 1.3 * dx, laplacian="msph")
        default = Operators(pts, 1.3 * dx)
        wall = time.perf_counter() - t0
        d = msph.derivatives(f)
        deriv = max(
            float(np.abs(d[c].to_numpy() - e).max() / max(1.0, np.abs(e).max())) for c, e in exact.items()
        )
        feasible = default._core.laplacian_residual() < 1e-6
        rows.append(
            {
                "resolution": n, "particles": len(msph), "derivatives_error": deriv,
                "msph_laplacian_error": float(np.abs(msph.laplacian(f) - 3.0).max() / 3.0),
                "default_laplacian_error": float(np.abs(default.laplacian(f) - 3.0)[feasible].max() / 3.0),
                "feasible_fraction": float(feasible.mean()), "wall_time": wall,
            }
        )  # fmt: skip
    return pl.DataFrame(rows)
