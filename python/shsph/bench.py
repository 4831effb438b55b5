"""Benchmarks (commands, never tests): ``shsph bench core`` and ``accuracy``
(``shsph bench speed`` is :mod:`shsph.speed`).

Times the MSPH core on 2D lattices with h = 1.2 dx (21 neighbours each,
itself included) at N over decades, on 1 and 2 threads:

* stencil build throughput: neighbour search + one 6x6 scaled moment system
  per particle + the compiled MSPH Laplacian (particles/s); also with all
  six derivative stencils, and the default (M-matrix, NNLS) Laplacian;
* Laplacian apply throughput (particle-updates/s) against SciPy's CSR mat-vec
  on the very same stencil (SciPy is single-threaded);
* memory of the compiled Laplacian per particle, and the effective memory
  traffic of one apply (bytes streamed per second) to compare with the
  machine's bandwidth.

Every figure is the median of ``repeats`` runs.
"""

from __future__ import annotations

import functools
import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import polars as pl

from shsph import _core

__all__ = ["core", "lattice"]


def lattice(n_side: int) -> tuple[npt.NDArray[np.float64], float]:
    """An n_side x n_side lattice on the unit square, flat row-major, and its spacing."""
    dx = 1.0 / (n_side - 1)
    x, y = np.meshgrid(np.arange(n_side) * dx, np.arange(n_side) * dx)
    return np.ascontiguousarray(np.column_stack([x.ravel(), y.ravel()]).ravel()), dx


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def core(
    sizes: Sequence[int] = (10_000, 100_000, 1_000_000),
    threads: Sequence[int] = (1, 2),
    repeats: int = 5,
    applies: int = 20,
    scipy_baseline: bool = True,
) -> pl.DataFrame:
    """Build and apply throughput of the compiled Laplacian; one row per (N, threads)."""
    rows = []
    for n_target in sizes:
        n_side = round(n_target**0.5)
        points, dx = lattice(n_side)
        n = n_side * n_side
        h = np.array([1.2 * dx])
        f = np.sin(points[0::2] * 3.0) * np.cos(points[1::2] * 2.0)
        scipy_rate = float("nan")
        for t in threads:
            build_s, full_s, default_s, apply_s, ops = _measure(points, h, f, t, repeats, applies)
            nnz = ops.nnz
            if scipy_baseline and np.isnan(scipy_rate):
                scipy_rate = _scipy_rate(ops, f, repeats, applies)
            # per update: one weight (8 B) and one index (4 B) per neighbour,
            # the row offset (8 B) and the output (8 B); gathers of f hit cache
            streamed = (12 * nnz + 16 * n) / apply_s
            rows.append(
                {
                    "n": n,
                    "threads": t,
                    "neighbours_mean": nnz / n,
                    "build_s": build_s,
                    "build_particles_per_s": n / build_s,
                    "build_all_derivatives_particles_per_s": n / full_s,
                    "build_default_laplacian_particles_per_s": n / default_s,
                    "apply_updates_per_s": n / apply_s,
                    "apply_interactions_per_s": nnz / apply_s,
                    "scipy_updates_per_s": scipy_rate,
                    "speedup_vs_scipy": (n / apply_s) / scipy_rate,
                    "stream_gb_per_s": streamed / 1e9,
                    "laplacian_bytes_per_particle": ops.memory_bytes / n,
                }
            )
    return pl.DataFrame(rows)


def _measure(
    points: npt.NDArray[np.float64],
    h: npt.NDArray[np.float64],
    f: npt.NDArray[np.float64],
    threads: int,
    repeats: int,
    applies: int,
) -> tuple[float, float, float, float, _core.Operators]:
    """Median build times (MSPH Laplacian only, all derivatives, the default
    M-matrix Laplacian once), apply time, and the MSPH operators."""

    def build(derivatives: bool = False, form: str = "msph") -> _core.Operators:
        return _core.Operators(points, 2, h, derivatives=derivatives, threads=threads, laplacian_form=form)

    build_s = _median_time(build, repeats)
    full_s = _median_time(lambda: build(True), max(1, repeats // 2))
    default_s = _median_time(lambda: build(False, "default"), 1)
    ops = build()
    apply_s = _median_time(lambda: ops.laplacian_repeat(f, applies), repeats) / applies
    return build_s, full_s, default_s, apply_s, ops


def _scipy_rate(ops: _core.Operators, f: npt.NDArray[np.float64], repeats: int, applies: int) -> float:
    try:
        import scipy.sparse as sp  # type: ignore[import-untyped]
    except ImportError:
        print("SciPy is not installed (pip install 'shsph[bench]'): no baseline")
        return float("nan")
    indptr, indices, data = ops.laplacian_csr()
    n = len(ops)
    mat = sp.csr_matrix((data, indices.astype(np.int32), indptr.astype(np.int64)), shape=(n, n))
    check = mat @ f
    if not np.array_equal(check, ops.laplacian(f)) and not np.allclose(
        check, ops.laplacian(f), rtol=1e-12, atol=1e-9 * np.abs(check).max()
    ):
        raise RuntimeError("SciPy and shsph disagree on the same stencil")

    def run() -> None:
        for _ in range(applies):
            mat @ f

    return n / (_median_time(run, repeats) / applies)


def machine() -> str:
    """A one-line description of the machine the figures come from."""
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, {platform.system()}"


def write(frame: pl.DataFrame, out: Path, name: str) -> Path:
    """Write a benchmark frame as CSV (temporary file, then rename)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.csv"
    tmp = path.with_suffix(".csv.tmp")
    frame.write_csv(tmp)
    tmp.replace(path)
    return path


ACCURACY_LAPLACIANS = ("default", "quartic", "brookshaw", "msph")
ACCURACY_INTEGRATORS = ("forward_euler", "ssp_rk3", "backward_euler", "crank_nicolson")


def accuracy(
    resolutions: Sequence[int] = (10, 20, 40, 80),
    laplacians: Sequence[str] = ACCURACY_LAPLACIANS,
    integrators: Sequence[str] = ACCURACY_INTEGRATORS,
) -> pl.DataFrame:
    """Error against the exact solution beside wall time, for each case
    (Bessel, sin-sin) x operator x integrator x resolution. Explicit
    integrators step at 0.9 of the stable limit, implicit ones at 0.25 dx
    (the quartic form: 0.5 dx^2, h = 1.6 dx; see :func:`shsph.validation.bessel`).
    Failures (an unstable operator, an axis particle the form cannot take)
    are rows with ``status`` set and null errors."""
    from shsph import validation
    from shsph.errors import ShsphError

    frames = []
    for case in (validation.bessel, validation.sin_sin):
        for lap in laplacians:
            for integ in integrators:
                for n in resolutions:
                    try:
                        f = case((n,), laplacian=lap, integrator=integ)
                        frames.append(f.with_columns(status=pl.lit("ok")))
                    except ShsphError as exc:
                        frames.append(
                            pl.DataFrame(
                                {
                                    "case": [case.__name__], "laplacian": [lap], "integrator": [integ],
                                    "resolution": [n], "dx": [1.0 / n],
                                    "status": [f"{type(exc).__name__}: {str(exc)[:120]}"],
                                }
                            )
                        )  # fmt: skip
    return pl.concat(frames, how="diagonal_relaxed")


def time_to_error(frame: pl.DataFrame, target: float = 1e-4) -> pl.DataFrame:
    """Per method: observed order and the wall time to reach an L2 error of
    ``target`` (log-log interpolation between bracketing resolutions; null if
    never reached)."""
    rows = []
    ok = frame.filter(pl.col("status") == "ok")
    for (case, lap, integ), g in ok.group_by("case", "laplacian", "integrator", maintain_order=True):
        g = g.sort("dx", descending=True)
        err, wall = g["error_l2"].to_numpy(), g["wall_time"].to_numpy()
        order = float(np.polyfit(np.log(g["dx"].to_numpy()), np.log(err), 1)[0]) if g.height > 1 else None
        reach = None
        for k in range(1, len(err)):
            if err[k - 1] >= target >= err[k]:
                s = (np.log(target) - np.log(err[k - 1])) / (np.log(err[k]) - np.log(err[k - 1]))
                reach = float(np.exp(np.log(wall[k - 1]) + s * (np.log(wall[k]) - np.log(wall[k - 1]))))
                break
        extrapolated = False
        if reach is None and len(err) and err[0] <= target:
            reach = float(wall[0])
        elif reach is None and len(err) > 1 and err[-1] < err[-2]:
            # beyond the finest run: extend the last segment in log-log
            s = (np.log(target) - np.log(err[-2])) / (np.log(err[-1]) - np.log(err[-2]))
            reach = float(np.exp(np.log(wall[-2]) + s * (np.log(wall[-1]) - np.log(wall[-2]))))
            extrapolated = True
        rows.append(
            {
                "case": case, "laplacian": lap, "integrator": integ, "order": order,
                "time_to_target": reach, "extrapolated": extrapolated,
            }
        )  # fmt: skip
    return pl.DataFrame(rows)


def plot_accuracy(frame: pl.DataFrame, path: Path) -> None:
    """Error against wall time, log-log, one line per method, Pareto front marked."""
    from shsph.plot import _pyplot

    plt = _pyplot()
    ok = frame.filter(pl.col("status") == "ok")
    cases = ok["case"].unique().sort().to_list()
    fig, axes = plt.subplots(1, len(cases), figsize=(6 * len(cases), 4.5), layout="constrained")
    for ax, case in zip(np.atleast_1d(axes), cases, strict=True):
        c = ok.filter(pl.col("case") == case)
        for (lap, integ), g in c.group_by("laplacian", "integrator", maintain_order=True):
            g = g.sort("wall_time")
            ax.loglog(g["wall_time"], g["error_l2"], "o-", ms=3, label=f"{lap} / {integ}")
        pts = c.select("wall_time", "error_l2").sort("wall_time").to_numpy()
        front, best = [], np.inf
        for t, e in pts:
            if e < best:
                front.append((t, e))
                best = e
        fx, fy = zip(*front, strict=True)
        ax.loglog(fx, fy, "k--", lw=2, label="Pareto front")
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel("L2 error")
        ax.set_title(case)
        ax.legend(fontsize="x-small")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def paper_timing(repeats: int = 3) -> pl.DataFrame:
    """Wall time of the paper study (three sizes, iron and alumina, 3 s at 1 us
    forward Euler) and with the exponential integrator at dt = 1 ms."""
    from shsph import cases
    from shsph.run import run

    rows = []
    for integ, dt in (("forward_euler", 1e-6), ("exponential", 1e-3)):
        scene = cases.centrifugal_thermite(integrator=integ, dt=dt)
        wall = _median_time(functools.partial(run, scene, progress=False), repeats)
        rows.append({"integrator": integ, "dt": dt, "steps": scene.steps, "wall_time": wall})
    return pl.DataFrame(rows)
