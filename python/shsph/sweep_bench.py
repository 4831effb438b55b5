"""``shsph bench sweep``: what a sweep costs beyond its solves.

:func:`overhead_benchmark` sweeps paper scenes on a local pool and
times them against ``shsph.run`` in a loop and against the same sweep one
run after another (:class:`_Inline`); :func:`_ceiling` is what the machine
gives two solvers side by side. A benchmark, not a test: it lives apart from
the sweep machinery it measures (:mod:`shsph.sweep`).
"""

from __future__ import annotations

import concurrent.futures as cf
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import polars as pl

from shsph.cases import centrifugal_thermite
from shsph.errors import InputError
from shsph.run import run
from shsph.scene import Scene
from shsph.speed import _rusage
from shsph.sweep import _read_status, _ready, default_pool, expand, local_pool, sweep

__all__ = ["overhead_benchmark"]


def _children_cpu() -> float:
    """CPU seconds of this process's waited-for children (NaN where unknown)."""
    return sum(_rusage(children=True))


class _Inline(cf.Executor):
    """Runs each task at once, in the caller's thread: a sweep one run after
    another, doing the same work (files included) as on a pool."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> cf.Future[Any]:
        fut: cf.Future[Any] = cf.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except Exception as exc:  # handed to the future, as a pool does
            fut.set_exception(exc)
        return fut


def _loop(scenes: Sequence[Scene]) -> tuple[float, float, list[float]]:
    """``shsph.run`` on every scene in turn in this process (no files): wall
    seconds, CPU seconds of this process, and each solve's wall seconds."""
    solves = []
    c0 = time.process_time()
    t0 = time.perf_counter()
    for s in scenes:
        t1 = time.perf_counter()
        run(s, progress=False)
        solves.append(time.perf_counter() - t1)
    return time.perf_counter() - t0, time.process_time() - c0, solves


def _solve_batch(scenes: Sequence[Scene]) -> float:
    """Solve ``scenes`` one after another (:func:`_loop`); the wall seconds.
    A task of :func:`_ceiling`."""
    return _loop(scenes)[0]


def _ceiling(scenes: Sequence[Scene], workers: int, executor: str) -> float:
    """Wall seconds for ``workers`` workers, started and idle before the clock
    starts, to solve ``scenes`` between them: one batch of an equal share each,
    no files, no per-run scheduling. What ``workers`` concurrent solvers get
    from this machine, the most any sweep could: the kept default pool's
    processes (threads of this process for ``executor="thread"``)."""
    pool: cf.Executor
    if executor == "thread":
        pool = cf.ThreadPoolExecutor(max_workers=workers)
    else:
        pool = default_pool(workers, len(scenes))
        cf.wait([pool.submit(_ready) for _ in range(workers)])
    try:
        t0 = time.perf_counter()
        batches = [pool.submit(_solve_batch, list(scenes[k::workers])) for k in range(workers)]
        for fut in batches:
            fut.result()
        return time.perf_counter() - t0
    finally:
        if executor == "thread":
            pool.shutdown(wait=True)


def overhead_benchmark(
    runs: int = 64,
    workers: int = 2,
    repeats: int = 1,
    dt: float = 1e-6,
    executor: str = "process",
    files: bool = True,
) -> pl.DataFrame:
    """Sweep ``runs`` paper scenes on ``workers`` local processes against
    running them one after another (``shsph.run`` in a loop, no files).

    ``executor``: ``"process"`` (a new local pool, :func:`local_pool`, as a
    session's first default sweep starts: spawned processes that each import
    shsph, numpy and polars, ~0.5 s of CPU apiece) or ``"thread"`` (a
    :class:`concurrent.futures.ThreadPoolExecutor` in this process: no
    start-up; the solver releases the GIL) or ``"warm"``
    (the kept default pool, :func:`default_pool`, started and idle before
    the clock starts: what every sweep after a session's first one sees;
    its workers are not reaped, so their CPU time is not in the CPU columns,
    which are then null). ``files=False``: the sweeps (parallel and serial)
    run without ``out``, so they do the loop's work (solve and summary, no
    histories or statuses written); the columns read from the statuses
    (worker_*, speedup_at_worker_speed, pool_start_s) are then null.

    The scene: the paper's (29 particles, 3 s) with forward Euler at
    ``dt`` (default 1 us, the paper's own step: 3e6 steps, ~0.4 s a solve
    on the development VM; 5e-6 gives scenes 5x shorter, whose sweep is
    dominated more by the workers' start), outputs every 10 ms; the grid
    sweeps g_level.
    Each repeat measures the one-after-another references (the loop and
    the serial sweep) just before and just after the parallel sweep and
    takes their mean, so that a drift of the machine's speed within the
    repeat reaches both sides of every ratio alike.
    Columns: sequential_s (the loop's mean), sequential_drift (the loop
    after the sweep over the loop before: 1 on a steady machine),
    parallel_s (until ``sweep`` returns: pool start,
    writing histories and statuses, the summary included; the workers' exit
    after it is not), speedup, serial_sweep_s (the same sweep, files and
    all, one run after another in this process: the same work as the
    parallel sweep, where ``sequential_s`` runs the solves alone),
    speedup_same_work (``serial_sweep_s / parallel_s``), solve_mean_s, overhead_ms (per run,
    ``(parallel_s * workers - runs * solve_mean_s) / runs``: all
    the time the workers spent beyond solving, pool start included),
    worker_overhead_ms (in the worker: task time minus solve, mean),
    worker_solve_mean_s (the solve in a worker, to compare with
    solve_mean_s: two concurrent solvers on a 2-vCPU VM ran 0-10% slower
    each than one alone), speedup_at_worker_speed (``runs *
    worker_solve_mean_s / parallel_s``: against a loop as fast as the
    workers' own solves, i.e. what the pool's own costs leave, whatever the
    machine shares between concurrent solvers), pool_start_s (from the
    pool's creation to the first run
    starting in a worker: spawning and importing shsph), and
    the CPU time of both (parent and the reaped workers: pool start,
    imports, writing, scheduling): sequential_cpu_s, parallel_cpu_s,
    cpu_overhead_ms per run, a figure that other load on the machine does
    not inflate; and the machine's own ceiling, measured after the sweep:
    ceiling_s (``workers`` started workers solving the same scenes in one
    batch each, no files: :func:`_ceiling`), ceiling_speedup
    (``sequential_s / ceiling_s``: two solvers side by side on this machine
    are slower than one alone, by whatever the hardware shares) and
    of_ceiling (``speedup / ceiling_speedup``: the fraction of the attainable
    speed-up the sweep delivered). One row per repeat.
    """
    if executor not in ("process", "thread", "warm"):
        raise InputError(f"executor: expected 'process', 'thread' or 'warm', got {executor!r}", "executor")
    base = centrifugal_thermite(dt=dt, output_interval=1e-2)
    grid = {"g_level": [200.0 + 2.5 * k for k in range(runs)]}
    rows = []

    def serial() -> float:
        """The same sweep (files and all, unless ``files=False``), one run after another here: wall s."""
        with tempfile.TemporaryDirectory(prefix="shsph-sweep-serial-") as tmp:
            t0 = time.perf_counter()
            frame = sweep(base, grid, executor=_Inline(), out=tmp if files else None, progress=False)
            wall = time.perf_counter() - t0
        assert frame["status"].eq("ok").all()
        return wall

    planned = expand(base, grid)  # the same runs (scenes, keys, paths) in every repeat
    scenes = [r.scene for r in planned]
    for _ in range(repeats):
        # the one-after-another references are measured before and after the
        # parallel sweep and averaged: this VM's speed drifts (1.6x within
        # minutes), and a drift during one repeat then reaches both sides alike
        before, cpu_before, solves = _loop(scenes)
        serial_before = serial()
        with tempfile.TemporaryDirectory(prefix="shsph-sweep-bench-") as tmp:
            if executor == "warm":
                kept = default_pool(workers, runs)
                cf.wait([kept.submit(_ready) for _ in range(workers)])
            c0, k0 = time.process_time(), _children_cpu()
            t0, wall0 = time.perf_counter(), time.time()
            pool: cf.Executor | None = (
                local_pool(workers)
                if executor == "process"
                else cf.ThreadPoolExecutor(max_workers=workers)
                if executor == "thread"
                else None
            )
            try:
                frame = sweep(
                    base, grid, executor=pool, out=tmp if files else None, progress=False, workers=workers
                )
                parallel = time.perf_counter() - t0  # the results are in hand
            finally:
                if pool is not None:
                    pool.shutdown(wait=True)
            parallel_cpu = time.process_time() - c0 + _children_cpu() - k0
            warm = executor == "warm"  # its workers are not reaped: their CPU is not counted
            st = [_read_status(Path(tmp) / r.path) or {} for r in planned] if files else []
        assert frame["status"].eq("ok").all()
        serial_after = serial()
        after, cpu_after, solves_after = _loop(scenes)
        solves += solves_after
        solve_mean = sum(solves) / len(solves)  # both loops' solves
        sequential = (before + after) / 2
        sequential_cpu = (cpu_before + cpu_after) / 2
        serial_sweep = (serial_before + serial_after) / 2
        ceiling = _ceiling(scenes, workers, executor)
        inside = [s["task_time"] - s["solve_time"] for s in st]
        worker_solves = [s["solve_time"] for s in st]
        first_start = min(s["finished"] - s["task_time"] for s in st) - wall0 if st else None
        rows.append(
            {
                "runs": runs,
                "executor": executor,
                "workers": workers,
                "files": files,
                "sequential_s": sequential,
                "sequential_drift": after / before,
                "parallel_s": parallel,
                "speedup": sequential / parallel,
                "serial_sweep_s": serial_sweep,
                "speedup_same_work": serial_sweep / parallel,
                "solve_mean_s": solve_mean,
                "overhead_ms": 1e3 * (parallel * workers - runs * solve_mean) / runs,
                "worker_overhead_ms": 1e3 * sum(inside) / len(inside) if st else None,
                "worker_solve_mean_s": sum(worker_solves) / len(st) if st else None,
                "speedup_at_worker_speed": sum(worker_solves) / parallel if st else None,
                "pool_start_s": first_start,
                "sequential_cpu_s": sequential_cpu,
                "parallel_cpu_s": None if warm else parallel_cpu,
                "cpu_overhead_ms": None if warm else 1e3 * (parallel_cpu - sequential_cpu) / runs,
                "ceiling_s": ceiling,
                "ceiling_speedup": sequential / ceiling,
                "of_ceiling": ceiling / parallel,  # speedup / ceiling_speedup
            }
        )
    nullable = (
        "parallel_cpu_s", "cpu_overhead_ms", "worker_overhead_ms", "worker_solve_mean_s",
        "speedup_at_worker_speed", "pool_start_s",
    )  # fmt: skip
    return pl.DataFrame(rows, schema_overrides=dict.fromkeys(nullable, pl.Float64))
