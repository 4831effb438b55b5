"""The speed harness's pieces on tiny cases (the harness itself is a command,
``shsph bench speed``; nothing here is timed)."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import polars as pl
import pytest
from shsph import _core, speed, validation

scipy = pytest.importorskip("scipy")


def test_baseline_bessel_matches_shsph_forward_euler() -> None:
    # the baseline steps the same matrix at the same step: the same error
    base = speed._baseline_decay(10, 0.05)
    mine = validation.bessel((10,), laplacian="default", integrator="forward_euler")
    assert base["steps"] == mine["steps"][0]
    assert base["error_l2"] == pytest.approx(mine["error_l2"][0], rel=1e-9)


def test_fused_step_matches_scipy_on_the_same_matrix() -> None:
    flat, dx, fixed = speed._lattice(40)
    h, one = np.array([1.2 * dx]), np.ones(1)
    t0 = 1.0 + np.sin(np.pi * flat[0::2]) * np.sin(np.pi * flat[1::2])
    solver = _core.HeatSolver(
        flat, 2, h, one, one, one, t0, np.zeros(1), laplacian="msph", fixed=fixed.tolist()
    )
    dt = 0.5 * solver.stability()["stable_dt_explicit"]
    ops = _core.Operators(flat, 2, h, derivatives=False, laplacian_form="msph")
    indptr, indices, data = ops.laplacian_csr()
    n = len(ops)
    mat = scipy.sparse.diags((~fixed).astype(float)) @ scipy.sparse.csr_matrix(
        (data, indices.astype(np.int32), indptr.astype(np.int64)), shape=(n, n)
    )
    t = t0.copy()
    for _ in range(7):
        t = t + dt * (mat @ t)
    solver.advance(7, dt)
    assert np.max(np.abs(solver.temperature() - t)) < 1e-12
    assert not np.array_equal(t, t0)


def test_scaling_and_targets_on_a_tiny_case() -> None:
    frame = speed.scaling(sizes=(400,), threads=(1, 2), repeats=1, steps=2, min_time=0.0)
    assert frame["code"].to_list() == ["shsph", "shsph", "numpy_scipy"]
    assert frame["build_repeats"].to_list() == [1, 1, 1]
    assert (frame["build_first_particles_per_s"] > 0).all()
    for col in ("build_particles_per_s", "step_updates_per_s", "interactions_per_s", "bytes_per_particle"):
        assert (frame[col] > 0).all(), col
    mine = frame.filter(pl.col("code") == "shsph")
    steal = mine["build_steal_fraction"]
    # a share of the CPUs' time, or NaN: no /proc/stat, or builds shorter
    # than one clock tick (10 ms), as these are
    assert all(math.isnan(s) or 0 <= s <= 1 for s in steal), steal.to_list()
    kernel, busy = mine["build_kernel_fraction"].to_list(), mine["build_cores_busy"].to_list()
    assert all(math.isnan(k) or 0 <= k <= 1 for k in kernel), kernel
    # CPU per wall second: more than nothing, never more than the cores (and a little timer slack)
    assert all(math.isnan(b) or 0 < b <= (os.cpu_count() or 1) + 0.5 for b in busy), busy
    assert frame.filter(pl.col("code") == "numpy_scipy")["build_kernel_fraction"].is_nan().all()
    goals = speed.targets(frame, {1: 1e10, 2: 2e10}, None, None, None)
    assert goals.height == 7
    assert goals["measured"].is_finite().all()
    assert set(goals.columns) == {"target", "measured", "goal", "met", "note"}


def test_read_bandwidth_is_positive_and_stream_sum_is_exact() -> None:
    data = np.arange(1 << 18, dtype=np.float64)
    assert _core.stream_sum(data, 2) == float(data.sum())
    assert speed.read_bandwidth(1, mib=8, repeats=1) > 0


def test_pysph_race_without_pysph_is_empty() -> None:
    runs, summary = speed.pysph_race((10,), (1,), python="/nonexistent/python")
    assert summary.height == 0
    assert isinstance(runs, pl.DataFrame)


def test_shuffled_cloud_is_renumbered_to_the_same_bits() -> None:
    frame = speed.shuffled(sizes=(900,), threads=1, repeats=1, steps=2)
    assert frame["order"].to_list() == ["lattice", "shuffled"]
    assert frame["same_bits"].all()
    assert (frame["step_updates_per_s"] > 0).all()
    assert (frame["build_particles_per_s"] > 0).all()


def test_bessel_race_takes_the_median_of_repeats() -> None:
    runs, summary = speed.bessel_race(
        resolutions=(8, 16), repeats=3, quartic_resolutions=(6, 8), min_time=0.0
    )
    ok = runs.filter(pl.col("status") == "ok")
    # CN, FE and the baseline at both resolutions, quartic CN at its two; the MSPH operator is refused
    assert ok.height == 8
    assert ok["repeats"].to_list() == [3] * 8
    assert ok.filter(pl.col("laplacian") == "quartic")["resolution"].to_list() == [6, 8]
    assert runs.filter(pl.col("laplacian") == "msph")["status"].str.starts_with("UnstableOperatorError").all()
    assert set(summary["code"]) == {"shsph", "numpy_scipy"}


def test_median_run_picks_the_middle_time_and_checks_the_errors() -> None:
    walls = iter([0.3, 0.1, 0.2])
    row = speed._median_run(lambda: pl.DataFrame({"wall_time": [next(walls)], "error_l2": [1e-4]}), 3, 0.0)
    assert row["wall_time"][0] == 0.2
    assert row["repeats"][0] == 3
    slow = speed._median_run(lambda: pl.DataFrame({"wall_time": [2.0], "error_l2": [1e-4]}), 3)
    assert slow["repeats"][0] == 1  # a run of a second or more is not repeated
    errs = iter([1e-4, 2e-4])
    with pytest.raises(AssertionError, match="disagree"):
        speed._median_run(lambda: pl.DataFrame({"wall_time": [0.1], "error_l2": [next(errs)]}), 2, 0.0)


def test_short_runs_are_repeated_until_min_time_and_at_most_max_repeats() -> None:
    quarter = speed._median_run(lambda: pl.DataFrame({"wall_time": [0.25], "error_l2": [1e-4]}), 3, 1.0)
    assert quarter["repeats"][0] == 4  # 3 runs took 0.75 s < 1 s: one more
    tiny = speed._median_run(lambda: pl.DataFrame({"wall_time": [1e-4], "error_l2": [1e-4]}), 3, 1.0)
    assert tiny["repeats"][0] == speed.MAX_REPEATS


def test_timings_repeat_to_min_time_within_the_bounds() -> None:
    calls: list[int] = []
    assert len(speed._timings(lambda: calls.append(1), 3, 0.0)) == 3
    assert len(calls) == 3
    times = speed._timings(lambda: calls.append(1), 1, 1e9)
    assert len(times) == speed.MAX_REPEATS  # never past the cap, however short the runs
    assert all(t >= 0 for t in times)


def test_cpu_split_of_runs() -> None:
    kernel, busy = speed._cpu_split([(2.0, 0.5), (1.0, 0.5)], 2.0)  # 3 s user, 1 s system in 2 s
    assert kernel == 0.25
    assert busy == 2.0
    assert all(math.isnan(v) for v in speed._cpu_split([(math.nan, math.nan)], 2.0))
    assert all(math.isnan(v) for v in speed._cpu_split([(0.0, 0.0)], 2.0))  # nothing counted
    assert all(math.isnan(v) for v in speed._cpu_split([], 2.0))
    use = speed._rusage()
    assert all(math.isnan(v) or v >= 0 for v in use)  # NaN only without `resource` (not Unix)


class _SlowToFree:
    """A result whose freeing takes 50 ms."""

    def __del__(self) -> None:
        time.sleep(0.05)


def test_timings_stop_the_clock_before_the_result_is_freed() -> None:
    usage: list[tuple[float, float]] = []
    times = speed._timings(_SlowToFree, 3, 0.0, usage)
    assert len(times) == len(usage) == 3
    # each run is an object's creation (microseconds): its 50 ms free is outside the clock
    assert max(times) < 0.05, times
    assert all(len(u) == 2 for u in usage)


def test_steal_fraction_from_cpu_ticks() -> None:
    assert speed._steal((10, 1000), (30, 1400)) == 20 / 400
    assert math.isnan(speed._steal(None, (30, 1400)))
    assert math.isnan(speed._steal((10, 1000), (10, 1000)))  # no time passed
    ticks = speed._cpu_ticks()
    if ticks is not None:  # Linux
        steal, total = ticks
        assert 0 <= steal <= total
