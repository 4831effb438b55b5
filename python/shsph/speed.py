"""The fixed-case speed harness, ``shsph bench speed --out DIR`` (a command,
never a test). Every figure is the median of ``repeats`` runs on this
machine, and every comparison is made in the same run on the same particles:

* :func:`scaling`: 2D lattices (h = 1.2 dx, 21 neighbours), N over decades,
  1 and 2 threads: the MSPH stencil build (neighbour search, one 6x6 system
  per particle, the compiled Laplacian; particles/s), the explicit heat step
  (forward Euler on the MSPH Laplacian with Dirichlet edges, the fused kernel;
  particle-updates/s and interactions/s), the operator's bytes per particle,
  and the same build and step in the vectorised NumPy/SciPy baseline of
  :mod:`shsph.baseline` (single-threaded SciPy CSR step on the very same
  stencil); the measured memory read bandwidth gives the roofline of a
  step that streams the stencil once (shsph's fused kernel reads it once per
  pass of up to four steps, so it may run above that roofline);
* :func:`bessel_race`: time to an L2 error of 1e-4 on the Bessel case,
  shsph's methods against the NumPy baseline with forward Euler at its
  stable step;
* :func:`pysph_race`: the planar sin-sin problem in PySPH (see
  :mod:`shsph.peers`) against shsph, at equal resolution and to PySPH's own
  best error;
* :func:`shsph.bench.paper_timing`: the paper study.
"""

from __future__ import annotations

import functools
import math
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl

from shsph import _core

__all__ = ["bessel_race", "plot", "pysph_race", "read_bandwidth", "scaling", "shuffled", "targets"]

H_RATIO = 1.2


# a timing is repeated at least ``repeats`` times and, while the runs so far
# took less than MIN_TIME seconds in all, again (at most MAX_REPEATS times;
# timeit's autorange idea): the median of three 25 ms builds moved 1.5x
# between runs of the harness on the development VM, and more runs narrow
# the part of that which is jitter between runs (not the VM's drift over
# minutes, which reaches every run of a figure alike)
MIN_TIME = 1.0
MAX_REPEATS = 25


def _again(times: Sequence[float], repeats: int, min_time: float) -> bool:
    """Whether a figure whose runs so far took ``times`` (s) takes another run:
    fewer than ``repeats``, or under ``min_time`` in all and fewer than
    :data:`MAX_REPEATS`."""
    return len(times) < max(1, repeats) or (sum(times) < min_time and len(times) < MAX_REPEATS)


def _timings(
    fn: Callable[[], object],
    repeats: int,
    min_time: float = MIN_TIME,
    usage: list[tuple[float, float]] | None = None,
) -> list[float]:
    """Wall times (s) of ``fn``'s runs, in order, as many as :func:`_again`
    says. Each run's result is dropped after its clock stops: freeing what a
    run built is not part of it (a 1e7 operator's ~2.8 GB take ~0.1 s to
    unmap, on one thread, whatever the thread count of the build). With
    ``usage``, each run's (user, system) CPU seconds (:func:`_rusage`, every
    thread of this process) are appended to it, (NaN, NaN) where unknown."""
    times: list[float] = []
    while _again(times, repeats, min_time):
        before = _rusage()
        t0 = time.perf_counter()
        result = fn()
        t1 = time.perf_counter()
        after = _rusage()
        del result
        times.append(t1 - t0)
        if usage is not None:
            usage.append((after[0] - before[0], after[1] - before[1]))
    return times


def _cpu_ticks() -> tuple[int, int] | None:
    """(steal, all) clock ticks of every CPU since boot, from /proc/stat
    (Linux; None elsewhere). On a virtual machine steal is the time its
    vCPUs were ready to run but the host ran something else."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    # user nice system idle iowait irq softirq steal (guest time is inside user)
    return (fields[7], sum(fields[:8])) if len(fields) >= 8 else None


def _steal(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float:
    """The fraction of the CPUs' time stolen by the host between two :func:`_cpu_ticks`."""
    if before is None or after is None or after[1] <= before[1]:
        return math.nan
    return (after[0] - before[0]) / (after[1] - before[1])


def _rusage(children: bool = False) -> tuple[float, float]:
    """(user, system) CPU seconds so far of this process, every thread
    included, or with ``children`` of its waited-for child processes (a
    process pool's workers once it is shut down); ``getrusage``, NaN where
    the platform has no ``resource``."""
    try:
        import resource
    except ImportError:
        return math.nan, math.nan
    use = resource.getrusage(resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF)
    return use.ru_utime, use.ru_stime


def _cpu_split(usage: Sequence[tuple[float, float]], wall: float) -> tuple[float, float]:
    """Of runs whose (user, system) CPU seconds are ``usage`` and whose wall
    times add up to ``wall``: the kernel's share of the CPU time (on a fresh
    operator mostly the page faults of its new memory) and the CPU seconds
    per wall second (how many cores they kept busy); NaN where unknown or no
    time was counted."""
    user, system = sum(u for u, _ in usage), sum(s for _, s in usage)
    cpu = user + system
    if not (cpu > 0):  # NaN (unknown) or nothing counted
        return math.nan, math.nan
    return system / cpu, cpu / wall if wall > 0 else math.nan


def _median(fn: Callable[[], object], repeats: int, min_time: float = MIN_TIME) -> float:
    """The median wall time (s) of ``fn``'s runs (see :func:`_timings`)."""
    return statistics.median(_timings(fn, repeats, min_time))


def read_bandwidth(threads: int, mib: int = 1024, repeats: int = 5) -> float:
    """Memory read bandwidth (bytes/s) of one parallel pass over ``mib`` MiB on ``threads`` threads."""
    data = np.ones(mib * (1 << 20) // 8)
    _core.stream_sum(data, threads)
    return data.nbytes / _median(lambda: _core.stream_sum(data, threads), repeats)


def _lattice(side: int) -> tuple[npt.NDArray[np.float64], float, npt.NDArray[np.bool_]]:
    """side^2 points on the unit square (flat, row-major), the spacing, and the edge particles."""
    from shsph.bench import lattice

    flat, dx = lattice(side)
    pts = flat.reshape(-1, 2)
    edge = 0.5 * dx
    fixed = (pts[:, 0] < edge) | (pts[:, 0] > 1 - edge) | (pts[:, 1] < edge) | (pts[:, 1] > 1 - edge)
    return flat, dx, fixed


def scaling(
    sizes: Sequence[int] = (1_000, 10_000, 100_000, 1_000_000),
    threads: Sequence[int] = (1, 2),
    repeats: int = 3,
    steps: int = 20,
    baseline_max: int = 1_000_000,
    min_time: float = MIN_TIME,
) -> pl.DataFrame:
    """One row per (N, code, threads): build and step throughput, memory.
    (Below 4096 particles shsph runs on the calling thread whatever
    ``threads`` says, so its 1- and 2-thread rows there are the same code.)

    The NumPy baseline builds its own stencil up to ``baseline_max``
    particles (default 1e6, the size of the issue's build target: one build
    there, 38 s and 10 GB on the development VM; one run above 2e5
    particles); above that its step runs on shsph's stencil (the same matrix).
    Each timing is the median of ``repeats`` runs or more (see
    :func:`_timings`; ``min_time``); columns ``build_repeats``,
    ``build_first_particles_per_s`` (the first of them) and, for shsph,
    ``build_steal_fraction`` (the share of the CPUs' time the host stole
    from this VM during those builds, /proc/stat; NaN where unknown): a
    build figure with a large one says more about the host than the code;
    ``build_kernel_fraction`` (the kernel's share of this process's CPU time
    in those builds, ``getrusage``: at 1e7 mostly the page faults of the
    operator's ~2.8 GB of new memory) and ``build_cores_busy`` (their CPU
    seconds per wall second)."""
    rows: list[dict[str, Any]] = []
    for n_target in sizes:
        rows += _scale_case(max(4, round(n_target**0.5)), threads, repeats, steps, baseline_max, min_time)
    return pl.DataFrame(rows)


def _scale_case(
    side: int, threads: Sequence[int], repeats: int, steps: int, baseline_max: int, min_time: float
) -> list[dict[str, Any]]:
    import scipy.sparse as sp  # type: ignore[import-untyped]

    from shsph import baseline

    flat, dx, fixed = _lattice(side)
    n = side * side
    reps = repeats  # at 1e7 too: one build there varied ~1.5x with the VM's page faults
    h = np.array([H_RATIO * dx])
    one = np.ones(1)
    t0 = 1.0 + np.sin(np.pi * flat[0::2]) * np.sin(np.pi * flat[1::2])
    solver = _core.HeatSolver(flat, 2, h, one, one, one, t0, np.zeros(1), laplacian="msph", fixed=fixed)
    dt = 0.5 * solver.stability()["stable_dt_explicit"]
    solver.advance(2, dt)  # warm: the stability check runs once
    rows = []

    def builder(t: int) -> Callable[[], _core.Operators]:
        return functools.partial(
            _core.Operators, flat, 2, h, derivatives=False, threads=t, laplacian_form="msph"
        )

    ops = None
    for t in threads:
        # the last thread count's operator goes before this one's builds: held
        # beside them, every build needs memory this process never touched, whose
        # first-touch page faults cost this VM 5-8x more system time (a 1e7
        # build on two threads then ran at 6.3e5/s instead of 1.8e6/s). One
        # thread count's builds run together, as a user's do: taking turns
        # with the other count's (four processes each way, alternating) moved
        # the 1e5 two-thread build's median ~7% down and the one-thread one
        # ~5% up (where the allocator's freed memory lies for the next build)
        ops = None
        # (the first of them, column build_first_particles_per_s: a one-off build)
        ticks, usage = _cpu_ticks(), list[tuple[float, float]]()
        times = _timings(builder(t), reps, min_time, usage)
        steal = _steal(ticks, _cpu_ticks())
        kernel, busy = _cpu_split(usage, sum(times))
        b, b_reps, b_first = statistics.median(times), len(times), times[0]
        ops = builder(t)()
        a = _median(functools.partial(solver.advance, steps, dt, threads=t), reps, min_time) / steps
        rows.append(
            {
                "n": n, "code": "shsph", "threads": t, "neighbours_mean": ops.nnz / n,
                "build_particles_per_s": n / b, "step_updates_per_s": n / a,
                "interactions_per_s": ops.nnz / a, "bytes_per_particle": ops.memory_bytes / n,
                "build_repeats": b_reps, "build_first_particles_per_s": n / b_first,
                "build_steal_fraction": steal, "build_kernel_fraction": kernel, "build_cores_busy": busy,
            }
        )  # fmt: skip
    assert ops is not None
    indptr, indices, data = ops.laplacian_csr()
    mat = sp.csr_matrix((data, indices.astype(np.int32), indptr.astype(np.int64)), shape=(n, n))
    del ops, solver
    if n <= baseline_max:
        pts = flat.reshape(-1, 2)
        built: list[Any] = []

        def numpy_build() -> None:
            built[:] = [baseline.msph_laplacian(pts, H_RATIO * dx)]

        # one run past 2e5 particles (38 s and 10 GB of memory at 1e6 on the
        # development VM): its noise is small against its time
        times = _timings(numpy_build, reps if n <= 200_000 else 1, min_time)
        b, b_reps, b_first = statistics.median(times), len(times), times[0]
        lap = built[0]
        if abs(lap - mat).max() > 1e-8 * abs(mat).max():
            raise RuntimeError("the NumPy baseline and shsph disagree on the same stencil")
    else:
        b, b_reps, b_first, lap = float("nan"), 0, float("nan"), mat
    free = sp.diags((~fixed).astype(np.float64)) @ lap  # Dirichlet rows do not change

    def scipy_steps() -> None:
        t = t0.copy()
        for _ in range(steps):
            t = baseline.step(free, t, dt)

    a = _median(scipy_steps, reps, min_time) / steps
    rows.append(
        {
            "n": n, "code": "numpy_scipy", "threads": 1, "neighbours_mean": lap.nnz / n,
            "build_particles_per_s": n / b, "step_updates_per_s": n / a,
            "interactions_per_s": lap.nnz / a,
            "bytes_per_particle": (lap.data.nbytes + lap.indices.nbytes + lap.indptr.nbytes) / n,
            "build_repeats": b_reps, "build_steal_fraction": math.nan,
            "build_kernel_fraction": math.nan, "build_cores_busy": math.nan,
            "build_first_particles_per_s": n / b_first,
        }
    )  # fmt: skip
    return rows


def shuffled(
    sizes: Sequence[int] = (100_000, 1_000_000),
    threads: int = 2,
    repeats: int = 3,
    steps: int = 20,
    min_time: float = MIN_TIME,
) -> pl.DataFrame:
    """The heat solver on a lattice listed row by row and on the same lattice
    shuffled (a cloud in no particular order): build (HeatSolver, i.e. the
    renumbering, the stencils and the state) and forward-Euler step
    throughput, and whether the temperatures agree bit for bit once put back
    in one order. The build runs on the default threads (every core), the steps
    on ``threads``. One row per (N, order)."""
    rows = []
    for n_target in sizes:
        side = max(4, round(n_target**0.5))
        flat, dx, fixed = _lattice(side)
        pts = flat.reshape(-1, 2)
        n = len(pts)
        perm = np.random.default_rng(1).permutation(n)
        h, one = np.array([H_RATIO * dx]), np.ones(1)
        temps: dict[str, npt.NDArray[np.float64]] = {}
        for order, idx in (("lattice", np.arange(n)), ("shuffled", perm)):
            p = pts[idx]
            t0 = 1.0 + np.sin(np.pi * p[:, 0]) * np.sin(np.pi * p[:, 1])
            make = functools.partial(
                _core.HeatSolver, np.ascontiguousarray(p.ravel()), 2, h, one, one, one, t0, np.zeros(1),
                laplacian="msph", fixed=fixed[idx],
            )  # fmt: skip
            build = _median(make, repeats, min_time)
            solver = make()
            dt = 0.5 * solver.stability()["stable_dt_explicit"]
            solver.advance(2, dt, threads=threads)
            step = (
                _median(functools.partial(solver.advance, steps, dt, threads=threads), repeats, min_time)
                / steps
            )
            temps[order] = solver.temperature()
            rows.append(
                {
                    "n": n, "order": order, "threads": threads, "build_particles_per_s": n / build,
                    "step_updates_per_s": n / step,
                }
            )  # fmt: skip
        # shuffled particle k is lattice particle perm[k]
        same = bool(np.array_equal(temps["lattice"][perm], temps["shuffled"]))
        rows[-1]["same_bits"] = rows[-2]["same_bits"] = same
    return pl.DataFrame(rows)


def _baseline_decay(n: int, t_end: float) -> dict[str, Any]:
    """The NumPy/SciPy baseline on the Bessel case at resolution n, forward
    Euler at 0.9 of its stable step.

    The MSPH Laplacian has growing modes on this case (its axis column) at
    every resolution, so no forward-Euler step is stable with it: the
    baseline therefore steps the stable operator shsph uses (the default
    M-matrix Laplacian, the very same CSR matrix) with SciPy, at the step
    from that operator's spectrum (the most favourable step for it), and is
    charged the NumPy MSPH assembly on the same particles as its build (the
    M-matrix assembly, an NNLS per particle, has no vectorised NumPy form;
    the MSPH one is cheaper, which favours the baseline)."""
    import scipy.sparse as sp

    from shsph import baseline, validation
    from shsph.heat import lattice

    dx = 1.0 / n
    pts = lattice(0.0, 1.0, 0.0, 1.0, dx)
    x, y = pts[:, 0], pts[:, 1]
    edge = 0.5 * dx
    shape = validation._j0(validation.J01 * x) * np.sin(np.pi * y)
    rate = validation.J01**2 + np.pi**2
    fixed = (x > 1 - edge) | (y < edge) | (y > 1 - edge)
    flat = np.ascontiguousarray(pts.ravel())
    h = np.array([H_RATIO * dx])
    one = np.ones(1)
    probe = _core.HeatSolver(
        flat, 2, h, one, one, one, one, np.zeros(1), geometry="axisymmetric", fixed=fixed
    )
    stable = probe.stability()["stable_dt_explicit"]
    ops = _core.Operators(flat, 2, h, derivatives=False, geometry="axisymmetric", laplacian_form="default")
    indptr, indices, data = ops.laplacian_csr()
    matrix = sp.csr_matrix(
        (data, indices.astype(np.int32), indptr.astype(np.int64)), shape=(len(ops), len(ops))
    )
    t0 = time.perf_counter()
    baseline.msph_laplacian(pts, H_RATIO * dx, "axisymmetric")  # the build it is charged
    build = time.perf_counter() - t0
    lap = sp.diags((~fixed).astype(np.float64)) @ matrix
    steps = math.ceil(t_end / (0.9 * stable))
    dt = t_end / steps
    temp = np.where(fixed, 0.0, shape) + 1.0
    t0 = time.perf_counter()
    for _ in range(steps):
        temp = baseline.step(lap, temp, dt)
    wall = build + time.perf_counter() - t0
    exact = 1.0 + np.where(fixed, 0.0, shape) * math.exp(-rate * t_end)
    err = (temp - exact)[~fixed]
    return {
        "case": "bessel", "laplacian": "default", "integrator": "forward_euler", "resolution": n, "dx": dx,
        "dt": dt, "steps": steps, "error_l2": float(np.sqrt(np.mean(err**2))),
        "error_max": float(np.abs(err).max()), "wall_time": wall, "build_time": build,
    }  # fmt: skip


def _baseline_frame(n: int, t_end: float) -> pl.DataFrame:
    return pl.DataFrame([_baseline_decay(n, t_end)])


def _failed(code: str, lap: str, integ: str, n: int, exc: Exception) -> pl.DataFrame:
    return pl.DataFrame(
        {
            "case": ["bessel"], "laplacian": [lap], "integrator": [integ], "resolution": [n],
            "dx": [1.0 / n], "code": [code], "status": [f"{type(exc).__name__}: {str(exc)[:100]}"],
        }
    )  # fmt: skip


def _median_run(run: Callable[[], pl.DataFrame], repeats: int, min_time: float = MIN_TIME) -> pl.DataFrame:
    """The run (a one-row frame with ``wall_time``) of median wall time over
    ``repeats`` runs, and more while they took under ``min_time`` seconds in
    all (:data:`MAX_REPEATS` at most: the quartic runs take half a
    millisecond); a run of a second or more is not repeated (the largest
    resolutions: their noise is small against their time), and the errors of
    every repeat must agree (the same computation)."""
    runs = [run()]
    walls = [runs[0]["wall_time"][0]]
    while walls[0] < 1.0 and _again(walls, repeats, min_time):
        runs.append(run())
        walls.append(runs[-1]["wall_time"][0])
    errs = {r["error_l2"][0] for r in runs}
    if len(errs) != 1:
        raise AssertionError(f"repeats of one run disagree: L2 errors {sorted(errs)}")
    runs.sort(key=lambda r: r["wall_time"][0])
    return runs[(len(runs) - 1) // 2].with_columns(repeats=pl.lit(len(runs)))


def bessel_race(
    resolutions: Sequence[int] = (10, 20, 40, 80, 160),
    target: float = 1e-4,
    t_end: float = 0.05,
    repeats: int = 3,
    quartic_resolutions: Sequence[int] = (6, 8, 10, 12, 16, 20),
    min_time: float = MIN_TIME,
) -> tuple[pl.DataFrame, pl.DataFrame]:
    """(runs, summary): the Bessel case in shsph (default Laplacian with
    Crank-Nicolson and forward Euler; MSPH with forward Euler, which fails:
    growing modes; the quartic Laplacian with Crank-Nicolson at h = 1.6 dx and
    dt = 0.5 dx^2, on ``quartic_resolutions``, the coarse grids where it meets
    ``target``) and in the NumPy/SciPy baseline (forward Euler at its stable
    step, see :func:`_baseline_decay`); each run's wall time is the median of
    ``repeats`` or more (:func:`_median_run`: runs of a second or more once;
    column ``repeats``); the
    summary has each method's time to reach ``target`` and its ratio to the
    baseline's."""
    from shsph import validation
    from shsph.bench import time_to_error
    from shsph.errors import ShsphError

    rows = []

    def shsph_run(n: int, lap: str, integ: str) -> None:
        try:
            f = _median_run(
                functools.partial(validation.bessel, (n,), laplacian=lap, integrator=integ, t_end=t_end),
                repeats,
                min_time,
            )
            rows.append(f.with_columns(code=pl.lit("shsph"), status=pl.lit("ok")))
        except ShsphError as exc:  # an MSPH operator with a growing mode: no stable step
            rows.append(_failed("shsph", lap, integ, n, exc))

    # the quartic runs are a few ms: first, close in time to the baseline's
    for n in quartic_resolutions:
        shsph_run(n, "quartic", "crank_nicolson")
    for n in resolutions:
        for lap, integ in (
            ("default", "crank_nicolson"),
            ("default", "forward_euler"),
            ("msph", "forward_euler"),
        ):
            shsph_run(n, lap, integ)
        try:
            rows.append(
                _median_run(functools.partial(_baseline_frame, n, t_end), repeats, min_time).with_columns(
                    code=pl.lit("numpy_scipy"), status=pl.lit("ok")
                )
            )
        except ShsphError as exc:
            rows.append(_failed("numpy_scipy", "default", "forward_euler", n, exc))
    runs = pl.concat(rows, how="diagonal_relaxed")
    summary = pl.concat(
        [
            time_to_error(runs.filter(pl.col("code") == code).drop("code"), target).with_columns(
                code=pl.lit(code)
            )
            for code in ("shsph", "numpy_scipy")
        ]
    )
    ref = summary.filter(pl.col("code") == "numpy_scipy")["time_to_target"][0]
    return runs, summary.with_columns(speedup_vs_baseline=ref / pl.col("time_to_target"), target=target)


def pysph_race(
    pysph_resolutions: Sequence[int] = (25, 50, 100),
    threads: Sequence[int] = (1, 2),
    shsph_resolutions: Sequence[int] = (10, 20, 25, 40, 50, 100),
    python: str | None = None,
) -> tuple[pl.DataFrame, pl.DataFrame]:
    """(runs, summary) on the planar sin-sin problem: PySPH (standard SPH
    conduction, forward Euler; :mod:`shsph.peers`) and shsph (its best method,
    the default Laplacian with Crank-Nicolson; and the same Brookshaw operator
    with forward Euler as PySPH). The summary gives shsph's time to reach
    PySPH's own best error (its largest run) against PySPH's time for that
    run, and the per-update speed of the same forward-Euler Brookshaw step at
    equal resolution. Empty frames when PySPH is unavailable."""
    from shsph import peers, validation
    from shsph.bench import time_to_error

    py = peers.pysph_sin_sin(tuple(pysph_resolutions), tuple(threads), python=python)
    ok = py.filter(pl.col("error_l2").is_not_null())
    if ok.is_empty():
        return py, pl.DataFrame()
    rows = []
    for lap, integ in (("default", "crank_nicolson"), ("brookshaw", "forward_euler")):
        f = validation.sin_sin(tuple(shsph_resolutions), laplacian=lap, integrator=integ)
        rows.append(f.with_columns(code=pl.lit("shsph"), threads=pl.lit(2)))
    mine = pl.concat(rows, how="diagonal_relaxed")
    runs = pl.concat(
        [
            mine,
            ok.select(
                "code", "resolution", "threads", "dt", "steps", "wall_time", "error_l2",
                laplacian=pl.lit("brookshaw"), integrator=pl.lit("forward_euler"), case=pl.lit("sin_sin"),
                dx=1.0 / pl.col("resolution"),
            ),
        ],
        how="diagonal_relaxed",
    )  # fmt: skip
    largest = ok.filter(pl.col("resolution") == ok["resolution"].max()).sort("wall_time")
    best_error, pysph_wall = float(largest["error_l2"][0]), float(largest["wall_time"][0])
    reach = time_to_error(mine.drop("code", "threads").with_columns(status=pl.lit("ok")), best_error)
    summary = reach.with_columns(
        target=best_error,
        pysph_time=pysph_wall,
        pysph_threads=int(largest["threads"][0]),
        speedup_vs_pysph=pysph_wall / pl.col("time_to_target"),
    )
    return runs, summary


def targets(
    scale: pl.DataFrame,
    bandwidth: dict[int, float],
    bessel: pl.DataFrame | None,
    pysph: pl.DataFrame | None,
    paper: pl.DataFrame | None,
) -> pl.DataFrame:
    """Issue 5's targets beside the figures measured in this run."""
    rows: list[dict[str, Any]] = []

    def add(name: str, measured: float | None, goal: float, ratio_to: str = "") -> None:
        met = measured is not None and not math.isnan(measured) and measured >= goal
        rows.append({"target": name, "measured": measured, "goal": goal, "met": met, "note": ratio_to})

    big = int(scale["n"].max())  # type: ignore[arg-type]
    at = scale.filter(pl.col("n") == big)

    def pick(code: str, threads: int, col: str) -> float:
        v = at.filter(pl.col("code") == code, pl.col("threads") == threads)[col]
        return float(v[0]) if len(v) else float("nan")

    build2, build1 = pick("shsph", 2, "build_particles_per_s"), pick("shsph", 1, "build_particles_per_s")
    step2 = pick("shsph", 2, "step_updates_per_s")
    scipy_step = pick("numpy_scipy", 1, "step_updates_per_s")
    base_build = scale.filter(pl.col("code") == "numpy_scipy", pl.col("build_particles_per_s").is_not_nan())
    add(f"build particles/s, 2 threads, N={big}", build2, 3e6)
    if base_build.height:
        nb = int(base_build["n"].max())  # type: ignore[arg-type]
        mine = scale.filter(pl.col("code") == "shsph", pl.col("threads") == 2, pl.col("n") == nb)
        ratio = float(mine["build_particles_per_s"][0]) / float(
            base_build.filter(pl.col("n") == nb)["build_particles_per_s"][0]
        )
        add(f"build speed-up vs NumPy (N={nb})", ratio, 60.0)
    steals = [pick("shsph", t, "build_steal_fraction") for t in (1, 2)]
    kernels = [pick("shsph", t, "build_kernel_fraction") for t in (1, 2)]
    notes = [
        f"{what} during the 1- / 2-thread builds: " + " / ".join(f"{v:.1%}" for v in values)
        for what, values in (("host steal", steals), ("kernel share of the CPU time", kernels))
        if not all(math.isnan(v) for v in values)
    ]
    busy = pick("shsph", 2, "build_cores_busy")
    if not math.isnan(busy):
        notes.append(f"cores busy in the 2-thread builds: {busy:.2f}")
    add(f"2-thread build speed-up, N={big}", build2 / build1, 1.8, "; ".join(notes))
    add(f"explicit step updates/s, 2 threads, N={big}", step2, 8e7)
    add(f"step speed-up vs SciPy CSR, N={big}", step2 / scipy_step, 2.0)
    bpu = float(at.filter(pl.col("code") == "shsph")["bytes_per_particle"][0])
    roof = bandwidth.get(2, float("nan")) / bpu
    add(
        "step / memory roofline (>= 1/1.5)", step2 / roof, 1 / 1.5,
        f"roofline {roof:.3g} updates/s = {bandwidth.get(2, float('nan')) / 1e9:.1f} GB/s / {bpu:.0f} B"
        " (one read of the stencil per step)",
    )  # fmt: skip
    add(f"operator bytes/particle <= 600 (N={big}; measured value is 600 / bytes)", 600 / bpu, 1.0)
    if bessel is not None and bessel.height:
        best = bessel.filter(pl.col("code") == "shsph")["speedup_vs_baseline"].max()
        add("Bessel time to 1e-4: speed-up vs NumPy forward Euler", best, 100.0)  # type: ignore[arg-type]
    if pysph is not None and pysph.height:
        add("sin-sin time to PySPH's best error: speed-up", pysph["speedup_vs_pysph"].max(), 100.0)  # type: ignore[arg-type]
    if paper is not None and paper.height:
        fe = float(paper.filter(pl.col("integrator") == "forward_euler")["wall_time"][0])
        ex = float(paper.filter(pl.col("integrator") == "exponential")["wall_time"][0])
        add("paper study at 1 us forward Euler: 1 s / wall", 1.0 / fe, 1.0, f"{fe:.3f} s")
        add("paper study, best integrator: 50 ms / wall", 0.05 / ex, 1.0, f"{ex * 1e3:.1f} ms")
    return pl.DataFrame(rows)


def plot(scale: pl.DataFrame, bessel: pl.DataFrame | None, pysph: pl.DataFrame | None, path: Path) -> None:
    """speed.png: step and build throughput against N; error against wall
    time on the Bessel case (vs the NumPy baseline) and the sin-sin case (vs PySPH)."""
    from shsph.plot import _pyplot

    plt = _pyplot()
    panels = 2 + (bessel is not None and bessel.height > 0) + (pysph is not None and pysph.height > 0)
    fig, axes = plt.subplots(1, panels, figsize=(5 * panels, 4.2), layout="constrained")
    for ax, col, title in (
        (axes[0], "step_updates_per_s", "explicit heat step"),
        (axes[1], "build_particles_per_s", "MSPH stencil build"),
    ):
        for (code, t), g in scale.group_by("code", "threads", maintain_order=True):
            g = g.filter(pl.col(col).is_not_nan()).sort("n")
            ax.loglog(g["n"], g[col], "o-", label=f"{code}, {t} thread{'s' if t > 1 else ''}")
        ax.set_xlabel("particles N")
        ax.set_ylabel("particle-updates/s" if "step" in col else "particles/s")
        ax.set_title(title)
        ax.legend(fontsize="small")
    k = 2
    for frame, title in ((bessel, "Bessel (axisymmetric)"), (pysph, "sin-sin (planar)")):
        if frame is None or frame.height == 0:
            continue
        ax = axes[k]
        k += 1
        if "threads" not in frame.columns:
            frame = frame.with_columns(threads=pl.lit(None, dtype=pl.Int64))
        frame = frame.filter(pl.col("error_l2").is_not_null())
        for (code, lap, integ, t), g in frame.group_by(
            "code", "laplacian", "integrator", pl.col("threads").fill_null(1), maintain_order=True
        ):
            g = g.sort("wall_time")
            ax.loglog(g["wall_time"], g["error_l2"], "o-", ms=3, label=f"{code}: {lap} / {integ} ({t}t)")
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel("L2 error")
        ax.set_title(title)
        ax.legend(fontsize="x-small")
    fig.savefig(path, dpi=110)
    plt.close(fig)
