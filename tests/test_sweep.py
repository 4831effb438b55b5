"""Parameter studies: shsph.sweep, its dataset, resume, executors (local, Dask), CLI, figure."""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import polars as pl
import pytest
import shsph
from polars.testing import assert_frame_equal
from shsph import cases, sweep_bench
from shsph.cli import main
from shsph.sweep import (
    HISTORY,
    STATUS,
    default_pool,
    expand,
    load_sweep,
    local_pool,
    release_pool,
    scene_key,
    tidy,
)

SWEEP = sys.modules["shsph.sweep"]  # the module (shsph.sweep is the function)

# about 30 ms a run: the paper scene, exponential integrator at 1 ms, outputs every 10 ms
BASE = cases.centrifugal_thermite(integrator="exponential", dt=1e-3, output_interval=1e-2)
GRID: dict[str, list[Any]] = {
    "peak_temperature": [2900.0, 3103.15],
    "g_level": [1.0, 280.0],
    "viscosity": ["literature", "paper_literal"],
}


def histories(out: Path) -> pl.DataFrame:
    """The whole study, read lazily through the glob, in a fixed order."""
    cols = ["peak_temperature", "g_level", "param_viscosity"]
    return (
        pl.scan_parquet(out / "**/*.parquet", hive_partitioning=True)
        .sort(*cols, "time", "particle")
        .collect()
    )


def statuses(out: Path) -> dict[str, tuple[int, dict[str, Any]]]:
    """Per run directory: the status file's mtime (ns) and content."""
    return {
        str(p.parent.relative_to(out)): (p.stat().st_mtime_ns, json.loads(p.read_text()))
        for p in out.rglob(STATUS)
    }


def consistent(out: Path) -> None:
    """Nothing half-written: every history has an ok status with its key and vice versa, no temp file."""
    assert not list(out.rglob("*.tmp"))
    hist = {p.parent for p in out.rglob(HISTORY)}
    ok = {p.parent for p in out.rglob(STATUS) if json.loads(p.read_text())["status"] == "ok"}
    assert hist == ok
    for d in hist:
        pl.read_parquet(d / HISTORY)  # readable


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[pl.DataFrame, Path]:
    """The uninterrupted local run (default executor: a process pool, one worker per core)."""
    out = tmp_path_factory.mktemp("reference")
    frame = shsph.sweep(BASE, GRID, out=out)
    return frame, out


# ------------------------------------------------------------------ the grid


def test_expand_order_and_fields() -> None:
    runs = expand(BASE, {"g_level": [1.0, 280.0], "peak_temperature": [2900.0, 3000.0, 3103.15]})
    assert [r.index for r in runs] == list(range(6))
    assert [(r.params["g_level"], r.params["peak_temperature"]) for r in runs][:4] == [
        (1.0, 2900.0), (1.0, 3000.0), (1.0, 3103.15), (280.0, 2900.0),
    ]  # fmt: skip
    assert runs[0].path == "g_level=1.0/peak_temperature=2900.0"
    # each value is what the case builder would give (same key = same scene)
    want = cases.centrifugal_thermite(
        integrator="exponential", dt=1e-3, output_interval=1e-2, g_level=1.0, peak_temperature=3000.0
    )
    assert runs[1].key == scene_key(want)
    assert runs[5].key == scene_key(BASE)  # 280 g and the default peak: the base scene itself
    # ints are floats; the spin as rpm; a viscosity set; diameter; a material filter
    (r,) = expand(BASE, {"g_level": [280]})
    assert r.key == scene_key(BASE)
    assert r.params == {"g_level": 280.0}
    (r,) = expand(BASE, {"rpm": [2700]})
    assert r.scene.spin.rpm == 2700.0
    assert r.scene.spin.g_level is None
    (r,) = expand(BASE, {"viscosity": ["paper"]})
    assert r.key == scene_key(
        cases.centrifugal_thermite(integrator="exponential", dt=1e-3, output_interval=1e-2, viscosity="paper")
    )
    (r,) = expand(BASE, {"diameter": [50e-6]})
    assert {p.diameter for p in r.scene.particles if p.material != "TiC"} == {50e-6}
    assert {p.diameter for p in r.scene.particles if p.material == "TiC"} == {1e-3}
    assert r.params == {"param_diameter": 50e-6}
    assert r.path == "param_diameter=5e-05"
    (r,) = expand(BASE, {"material": ["iron"]})
    assert {p.material for p in r.scene.particles} == {"iron", "TiC"}


def test_scene_key_is_stable() -> None:
    again = cases.centrifugal_thermite(integrator="exponential", dt=1e-3, output_interval=1e-2)
    assert scene_key(again) == scene_key(BASE)
    assert scene_key(BASE.replace(notes=("anything",))) == scene_key(BASE)  # notes are not the scene
    assert scene_key(BASE.replace(gravity=9.80665000001)) != scene_key(BASE)
    assert len(scene_key(BASE)) == 64


def test_scene_key_fast_path_for_float_lists_is_the_generic_encoding() -> None:
    from shsph.sweep import _canonical

    values = [1.0, -0.0, 280.0, 1e-300, float("inf"), float("-inf"), float("nan")]
    assert _canonical(values) == [_canonical(v) for v in values]
    assert _canonical(tuple(values)) == [_canonical(v) for v in values]
    mixed = [1.0, 2, True]  # not all floats: the generic path, ints as floats, bools kept
    assert _canonical(mixed) == [1.0, 2.0, True]


def test_scene_key_fast_path_for_leaves_is_the_generic_encoding() -> None:
    import numpy as np
    from shsph.sweep import _canonical

    # a float takes the leaf fast path, a numpy float the general numeric one: the same encoding
    for v in (2.5, -0.0, 1e-300, float("inf"), float("-inf"), float("nan")):
        assert repr(_canonical(v)) == repr(_canonical(np.float64(v)))
    assert _canonical(True) is True
    assert _canonical(np.bool_(False)) is False
    assert _canonical("iron") == "iron"
    assert _canonical(None) is None
    assert _canonical(280) == _canonical(280.0) == 280.0


def test_local_pool_caps_the_workers_threads_and_restores_the_environment() -> None:
    # polars sizes its pool at import, before a worker's initializer runs: the caps must be in the
    # environment the workers are spawned with, and the parent's environment must be left as it was
    before = {k: os.environ.get(k) for k in ("RAYON_NUM_THREADS", "POLARS_MAX_THREADS")}
    pool = local_pool(2)
    try:
        assert {k: os.environ.get(k) for k in before} == before
        share = max(1, (os.cpu_count() or 1) // 2)
        got = [pool.submit(pl.thread_pool_size).result() for _ in range(4)]
        if before["POLARS_MAX_THREADS"] is None:
            assert got == [share] * 4
        env = pool.submit(os.getenv, "RAYON_NUM_THREADS").result()
        assert env == (before["RAYON_NUM_THREADS"] or str(share))
    finally:
        pool.shutdown(wait=True)


def _pids(out: Path) -> set[int]:
    return {v[1]["pid"] for v in statuses(out).values()}


def test_default_pool_is_kept_between_sweeps_and_replaced_when_released(tmp_path: Path) -> None:
    """The second default sweep runs on the first one's workers (no start-up); the
    results do not depend on it; release_pool stops them and the next sweep starts anew."""
    release_pool()
    grid = {"g_level": [1.0, 140.0, 280.0, 420.0]}
    first = shsph.sweep(BASE, grid, out=tmp_path / "a", workers=2)
    pool = default_pool(2)  # the kept one
    workers = set(pool._processes)
    assert _pids(tmp_path / "a") <= workers
    assert len(workers) == 2
    second = shsph.sweep(BASE, grid, out=tmp_path / "b", workers=2)
    assert default_pool(2) is pool
    assert _pids(tmp_path / "b") <= workers
    assert_frame_equal(second, first, check_exact=True)
    release_pool()
    third = shsph.sweep(BASE, grid, out=tmp_path / "c", workers=2)
    assert not _pids(tmp_path / "c") & workers  # new processes
    assert_frame_equal(third, first, check_exact=True)
    # a pool of another size is not reused: a sweep asking for one worker gets its own
    fourth = shsph.sweep(BASE, grid, out=tmp_path / "d", workers=1)
    assert len(_pids(tmp_path / "d")) == 1
    assert_frame_equal(fourth, first, check_exact=True)
    release_pool()


@pytest.mark.parametrize(
    ("grid", "match"),
    [
        ({}, r"^grid: give at least one field"),
        ({"nonsense": [1.0]}, r"^grid\.nonsense: unknown field; expected one of \["),
        ({"dt": []}, r"^grid\.dt: the list of values is empty"),
        ({"dt": 1e-3}, r"^grid\.dt: expected a list of values"),
        ({"dt": "1e-3"}, r"^grid\.dt: expected a list of values"),
        ({"g_level": [1.0, "x"]}, r"^grid\.g_level\[1\]: value is 'x'; expected a number"),
        ({"g_level": [True]}, r"^grid\.g_level\[0\]: value is True; expected a number"),
        ({"g_level": [float("nan")]}, r"^grid\.g_level\[0\]: value is nan; expected a finite number"),
        ({"viscosity": [3]}, r"^grid\.viscosity\[0\]: value is 3; expected a non-empty string"),
        ({"g_level": [1.0, 2.0, 1]}, r"^grid\.g_level\[2\]: 1\.0 repeats grid\.g_level\[0\]"),
        ({"g_level": [1.0], "rpm": [100.0]}, r"^grid\.rpm: sweep the spin as g_level or as rpm, not both"),
        ({"dt": [1e-3, -1.0]}, r"^grid\.dt\[1\] = -1\.0: dt: value is -1\.0; it must be a positive"),
        ({"viscosity": ["honey"]}, r"^grid\.viscosity\[0\] = 'honey': viscosity: unknown parameter set"),
        ({"material": ["gold"]}, r"^grid\.material\[0\] = 'gold': no moving particle has material 'gold'"),
        ({"peak_temperature": [2000.0]}, r"^grid\.peak_temperature\[0\] = 2000\.0: .* must exceed"),
        ({"integrator": ["rk4"]}, r"^grid\.integrator\[0\] = 'rk4': integrator: unknown 'rk4'"),
        ({"dt": [1e-3, 7e-4], "t_end": [3.0]}, r"^grid\.dt\[1\] = 0\.0007: t_end: 3\.0 s is not a whole"),
    ],
)
def test_grid_errors(grid: dict[str, Any], match: str) -> None:
    with pytest.raises(shsph.InputError, match=match):
        expand(BASE, grid)
    with pytest.raises(ValueError, match=match):  # InputError is a ValueError, and sweep checks first
        shsph.sweep(BASE, grid)


def test_sweep_toml_errors_name_the_line(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('dt = 1e-3\nintegrator = "exponential"\n\n[grid]\ng_level = [1.0]\nspeed = [2.0]\n')
    with pytest.raises(shsph.InputError, match=r"grid\.speed: unknown field.*\(s\.toml line 6\)"):
        load_sweep(path)
    path.write_text("dt = 1e-3\n[grid]\ng_level = [1.0]\npeak_temperature = []\n")
    with pytest.raises(
        shsph.InputError, match=r"grid\.peak_temperature: the list of values is empty.*line 4"
    ):
        load_sweep(path)
    path.write_text("dt = 1e-3\n")
    with pytest.raises(shsph.InputError, match=r"grid: s\.toml needs a \[grid\] table"):
        load_sweep(path)
    path.write_text("dt = -1e-3\n[grid]\ng_level = [1.0]\n")
    with pytest.raises(shsph.InputError, match=r"dt: value is -0\.001.*\(s\.toml line 1\)"):
        load_sweep(path)


# ------------------------------------------------------------------ the dataset


def test_local_sweep_frame_and_hive_layout(reference: tuple[pl.DataFrame, Path]) -> None:
    frame, out = reference
    assert frame.height == 8
    assert frame["run"].to_list() == list(range(8))
    assert frame.columns[:7] == [
        "run",
        "peak_temperature",
        "g_level",
        "param_viscosity",
        "status",
        "error",
        "key",
    ]
    assert frame["status"].to_list() == ["ok"] * 8
    assert frame["error"].null_count() == 8
    assert frame.schema["peak_temperature"] == pl.Float64
    assert frame.schema["param_viscosity"] == pl.String
    for metric in ("infiltration_depth", "arrest_time", "peak_velocity", "diameter"):
        assert f"{metric}.iron.dp1" in frame.columns
        assert f"{metric}.alumina.dp3" in frame.columns
    # a row equals the run's own summary
    row = frame.row(6, named=True)  # 3103.15 K, 280 g, literature: the base scene
    assert (row["peak_temperature"], row["g_level"], row["param_viscosity"]) == (3103.15, 280.0, "literature")
    res = shsph.run(BASE)
    for m, c, depth, arrest, peak in res.summary.select(
        "material", "size_code", "infiltration_depth", "arrest_time", "peak_velocity"
    ).iter_rows():
        assert (row[f"infiltration_depth.{m}.{c}"], row[f"arrest_time.{m}.{c}"]) == (depth, arrest)
        assert row[f"peak_velocity.{m}.{c}"] == peak
    long = tidy(frame)
    assert long.height == 8 * 6
    assert set(long["size_code"]) == {"dp1", "dp2", "dp3"}
    # the layout: one level per swept field, grid order
    d = out / "peak_temperature=3103.15" / "g_level=280.0" / "param_viscosity=literature"
    assert (d / HISTORY).exists()
    assert json.loads((d / STATUS).read_text())["status"] == "ok"
    assert len(list(out.rglob(HISTORY))) == 8
    assert {p.name for p in out.iterdir() if p.is_file()} == {"summary.csv", "summary.arrow", "sweep.json"}
    assert_frame_equal(pl.read_ipc(out / "summary.arrow"), frame, check_exact=True)
    assert pl.read_csv(out / "summary.csv").height == 8
    consistent(out)
    # the whole study through the glob, lazily; the history is the run's, plus the swept values
    study = histories(out)
    assert study.height == 8 * res.history.height
    one = study.filter(
        (pl.col("peak_temperature") == 3103.15)
        & (pl.col("g_level") == 280.0)
        & (pl.col("param_viscosity") == "literature")
    )
    assert_frame_equal(one.select(res.history.columns), res.history, check_exact=True)
    # without hive_partitioning the swept columns are there too (each file holds them)
    plain = (
        pl.scan_parquet(out / "**/*.parquet").select("peak_temperature", "param_viscosity").unique().collect()
    )
    assert plain.height == 4
    # the same sweep again: nothing to do, the same frame, no file touched
    before = statuses(out)
    again = shsph.sweep(BASE, GRID, out=out)
    assert_frame_equal(again, frame, check_exact=True)
    assert statuses(out) == before


def test_dask_local_cluster_equals_local(reference: tuple[pl.DataFrame, Path], tmp_path: Path) -> None:
    distributed = pytest.importorskip("dask.distributed")
    frame, out = reference
    toml = tmp_path / "sweep.toml"
    toml.write_text(
        'integrator = "exponential"\ndt = 1e-3\noutput_interval = 1e-2\n\n[grid]\n'
        "peak_temperature = [2900.0, 3103.15]\ng_level = [1.0, 280.0]\n"
        'viscosity = ["literature", "paper_literal"]\n'
    )
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        on_dask = shsph.sweep(BASE, GRID, client=client, out=tmp_path / "dask")
        via_executor = shsph.sweep(BASE, GRID, executor=client.get_executor())
        # the CLI against the scheduler's address
        args = ["--scheduler", cluster.scheduler_address, "--no-figures", "--no-progress"]
        assert main(["sweep", str(toml), "--out", str(tmp_path / "cli"), *args]) == 0
        pids = {s["pid"] for _, s in statuses(tmp_path / "dask").values()}
        worker_pids = set(client.run(os.getpid).values())
    assert pids <= worker_pids
    assert os.getpid() not in pids
    assert_frame_equal(on_dask, frame, check_exact=True)
    assert_frame_equal(via_executor, frame, check_exact=True)
    assert_frame_equal(pl.read_ipc(tmp_path / "cli" / "summary.arrow"), frame, check_exact=True)
    assert_frame_equal(histories(tmp_path / "dask"), histories(out), check_exact=True)


# ------------------------------------------------------------------ failures, interrupts, resume


def test_failed_run_is_recorded_and_retried(
    reference: tuple[pl.DataFrame, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    frame, ref_out = reference
    real = SWEEP.run
    calls: list[float] = []

    def flaky(scene: shsph.Scene, progress: bool | None = None) -> shsph.Result:
        calls.append(scene.spin.g_level)
        if scene.spin.g_level == 1.0 and scene.materials["iron"].viscosity.activation_energy == 706e3:
            raise shsph.NumericalError("injected failure")
        return real(scene, progress=progress)

    monkeypatch.setattr(SWEEP, "run", flaky)
    with cf.ThreadPoolExecutor(2) as pool:  # in-process, so the patched run is the one called
        first = shsph.sweep(BASE, GRID, executor=pool, out=tmp_path)
    failed = first.filter(pl.col("status") == "failed")
    assert failed["run"].to_list() == [1, 5]
    assert failed["error"].to_list() == ["NumericalError: injected failure"] * 2
    assert failed["infiltration_depth.iron.dp1"].null_count() == 2
    ok = first.filter(pl.col("status") == "ok")
    assert_frame_equal(ok, frame.filter(pl.col("run").is_in(ok["run"].implode())), check_exact=True)
    assert (
        json.loads(
            (
                tmp_path / "peak_temperature=2900.0/g_level=1.0/param_viscosity=paper_literal" / STATUS
            ).read_text()
        )["error"]
        == "NumericalError: injected failure"
    )
    consistent(tmp_path)
    # again, healed: only the two failed runs are run
    monkeypatch.setattr(SWEEP, "run", real)
    calls.clear()
    before = statuses(tmp_path)
    with cf.ThreadPoolExecutor(2) as pool:
        second = shsph.sweep(BASE, GRID, executor=pool, out=tmp_path)
    after = statuses(tmp_path)
    changed = sorted(k for k in after if after[k] != before[k])
    assert changed == [
        "peak_temperature=2900.0/g_level=1.0/param_viscosity=paper_literal",
        "peak_temperature=3103.15/g_level=1.0/param_viscosity=paper_literal",
    ]
    assert_frame_equal(second, frame, check_exact=True)
    assert_frame_equal(histories(tmp_path), histories(ref_out), check_exact=True)


def test_interrupt_then_resume(
    reference: tuple[pl.DataFrame, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ctrl-C (a KeyboardInterrupt in the main thread) while the third run is solving."""
    # a process started in the background inherits SIGINT ignored, and Python then
    # installs no KeyboardInterrupt handler: install it for this test
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _interrupt_then_resume(reference, tmp_path, monkeypatch)
    finally:
        signal.signal(signal.SIGINT, previous)


def _interrupt_then_resume(
    reference: tuple[pl.DataFrame, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    frame, ref_out = reference
    real = SWEEP.run
    started: list[int] = []

    def interrupting(scene: shsph.Scene, progress: bool | None = None) -> shsph.Result:
        started.append(1)
        if len(started) == 3:
            signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)  # what Ctrl-C does
            time.sleep(0.2)  # still mid-run when the sweep stops
        return real(scene, progress=progress)

    monkeypatch.setattr(SWEEP, "run", interrupting)
    pool = cf.ThreadPoolExecutor(1)
    with pytest.warns(RuntimeWarning, match=r"sweep interrupted: [12] of 8 runs finished, [67] not run"):
        partial = shsph.sweep(BASE, GRID, executor=pool, out=tmp_path)
    pool.shutdown(wait=True)  # the run in flight finishes (and is kept: it was written atomically)
    # the main thread may not have taken the second run's answer before the signal
    n_ok = partial["status"].eq("ok").sum()
    assert partial["status"].to_list() == ["ok"] * n_ok + ["interrupted"] * (8 - n_ok)
    assert_frame_equal(partial.head(n_ok), frame.head(n_ok).select(partial.columns), check_exact=True)
    assert_frame_equal(pl.read_ipc(tmp_path / "summary.arrow"), partial, check_exact=True)
    assert len(started) <= 4  # the queued runs were cancelled (one may have begun in the race)
    consistent(tmp_path)
    kept = statuses(tmp_path)
    assert len(kept) == len(started)  # every run that began finished whole; none half-written
    # again: only the runs never started are run; the finished ones are untouched
    rerun: list[int] = []

    def counting(scene: shsph.Scene, progress: bool | None = None) -> shsph.Result:
        rerun.append(1)
        return real(scene, progress=progress)

    monkeypatch.setattr(SWEEP, "run", counting)
    with cf.ThreadPoolExecutor(2) as threads:
        final = shsph.sweep(BASE, GRID, executor=threads, out=tmp_path)
    after = statuses(tmp_path)
    assert all(after[k] == kept[k] for k in kept)
    assert len(rerun) == 8 - len(kept)
    assert_frame_equal(final, frame, check_exact=True)
    assert_frame_equal(histories(tmp_path), histories(ref_out), check_exact=True)
    assert len(list(tmp_path.rglob(HISTORY))) == 8
    consistent(tmp_path)


def test_killed_worker_then_resume(tmp_path: Path) -> None:
    """SIGKILL a worker process mid-run: its runs fail (not the sweep), the rerun finishes the rest."""
    base = BASE.replace(t_end=0.5)
    grid = {"g_level": [1.0, 280.0], "dt": [1e-3, 2e-6]}  # runs 1 and 3 take about 0.1 s each
    pool = local_pool(2)
    out = tmp_path / "study"
    first_fast = out / "g_level=1.0" / "dt=0.001" / STATUS

    def killer() -> None:
        deadline = time.monotonic() + 60
        while not first_fast.exists() and time.monotonic() < deadline:
            time.sleep(0.005)
        done_by = json.loads(first_fast.read_text())["pid"]
        others = [pid for pid in pool._processes if pid != done_by]  # the one solving run 1
        os.kill(others[0] if others else done_by, signal.SIGKILL)

    thread = threading.Thread(target=killer)
    thread.start()
    try:
        first = shsph.sweep(base, grid, executor=pool, out=out)
    finally:
        thread.join()
        pool.shutdown(wait=True)
    assert first["status"][0] == "ok"
    failed = first.filter(pl.col("status") == "failed")
    assert failed.height >= 1
    assert failed["error"].str.contains("BrokenProcessPool").all()
    consistent(out)
    kept = {k: v for k, v in statuses(out).items() if v[1]["status"] == "ok"}
    final = shsph.sweep(base, grid, out=out)
    after = statuses(out)
    assert all(after[k] == kept[k] for k in kept)  # finished runs are not recomputed
    assert final["status"].to_list() == ["ok"] * 4
    with cf.ThreadPoolExecutor(2) as threads:  # an uninterrupted run for comparison
        clean = shsph.sweep(base, grid, executor=threads, out=tmp_path / "clean")
    assert_frame_equal(final, clean, check_exact=True)
    cols = ["g_level", "dt", "time", "particle"]
    assert_frame_equal(
        pl.scan_parquet(out / "**/*.parquet", hive_partitioning=True).sort(cols).collect(),
        pl.scan_parquet(tmp_path / "clean" / "**/*.parquet", hive_partitioning=True).sort(cols).collect(),
        check_exact=True,
    )
    consistent(out)


def test_changed_base_reruns_and_other_fields_refused(tmp_path: Path) -> None:
    grid = {"g_level": [1.0, 280.0]}
    with cf.ThreadPoolExecutor(2) as pool:
        a = shsph.sweep(BASE, grid, executor=pool, out=tmp_path)
        before = statuses(tmp_path)
        b = shsph.sweep(BASE.replace(gravity=0.0), grid, executor=pool, out=tmp_path)
    after = statuses(tmp_path)
    assert all(after[k][1]["key"] != before[k][1]["key"] for k in before)  # keyed by the scene, rerun
    assert a["key"].to_list() != b["key"].to_list()
    assert b["status"].to_list() == ["ok", "ok"]
    with pytest.raises(
        shsph.InputError, match=r"out: .* holds a sweep over \['g_level'\]; this one sweeps \['rpm'\]"
    ):
        shsph.sweep(BASE, {"rpm": [100.0]}, out=tmp_path)


# ------------------------------------------------------------------ CLI and figure


def test_cli_sweep(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    toml = tmp_path / "sweep.toml"
    toml.write_text(
        'integrator = "exponential"\ndt = 1e-3\noutput_interval = 1e-2\n\n'
        "[grid]\npeak_temperature = [2900.0, 3103.15]\ng_level = [1, 10]\n"
    )
    out = tmp_path / "out"
    assert main(["sweep", str(toml), "--out", str(out), "--workers", "2"]) == 0
    cap = capsys.readouterr()
    assert "sweep: 4 runs over peak_temperature, g_level" in cap.out
    assert "4 ok" in cap.out
    assert "] 4/4 runs" in cap.err  # the progress bar
    assert (out / "sweep.png").stat().st_size > 10_000
    frame = pl.read_ipc(out / "summary.arrow")
    assert frame["status"].to_list() == ["ok"] * 4
    assert frame["g_level"].to_list() == [1.0, 10.0, 1.0, 10.0]
    assert len(list(out.rglob(HISTORY))) == 4
    scene, grid = load_sweep(toml)
    assert_frame_equal(shsph.sweep(scene, grid, out=out), frame, check_exact=True)
    capsys.readouterr()
    assert main(["sweep", str(toml), "--out", str(out), "--no-figures"]) == 0
    assert "4/4 runs, 4 already done" in capsys.readouterr().err
    toml.write_text("[grid]\ng_level = [1, 1]\n")
    assert main(["sweep", str(toml), "--out", str(out)]) == 2
    assert "grid.g_level[1]: 1.0 repeats grid.g_level[0] (sweep.toml line 2)" in capsys.readouterr().err


def test_plot_sweep(reference: tuple[pl.DataFrame, Path], tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt
    import shsph.plot

    frame, _ = reference
    fig = shsph.plot.sweep(frame, tmp_path / "sweep.png")
    try:
        left, right = fig.axes[:2]
        assert left.get_ylabel() == "infiltration depth (mm)"
        assert right.get_ylabel() == "arrest time (s)"
        # one line per material and (peak temperature, spin, viscosity set): 2 x 8
        assert len(left.get_lines()) == len(right.get_lines()) == 16
        xs = sorted({round(x) for line in left.get_lines() for x in line.get_xdata()})
        assert xs == [70, 100, 120]  # the three sizes, um
        assert (tmp_path / "sweep.png").stat().st_size > 10_000
        # failed and unfinished runs are left out
        some = frame.with_columns(
            status=pl.when(pl.col("run") < 4).then(pl.lit("failed")).otherwise(pl.col("status"))
        )
        assert len(shsph.plot.sweep(some).axes[0].get_lines()) == 8
    finally:
        plt.close("all")


def test_inline_sweep_one_after_another_equals_the_pool(
    reference: tuple[pl.DataFrame, Path], tmp_path: Path
) -> None:
    # the benchmark's "same work, one run after another": the same frame and dataset
    frame, out = reference
    serial = shsph.sweep(BASE, GRID, executor=sweep_bench._Inline(), out=tmp_path)
    assert_frame_equal(serial, frame)
    assert_frame_equal(histories(tmp_path), histories(out))


def test_overhead_benchmark_columns_on_a_tiny_sweep() -> None:
    frame = sweep_bench.overhead_benchmark(runs=2, workers=1, repeats=1, dt=1e-4, executor="thread")
    assert frame.height == 1
    row = frame.row(0, named=True)
    for col in (
        "sequential_s",
        "sequential_drift",
        "parallel_s",
        "serial_sweep_s",
        "solve_mean_s",
        "worker_solve_mean_s",
    ):
        assert row[col] > 0, col
    assert row["speedup"] == pytest.approx(row["sequential_s"] / row["parallel_s"])
    assert row["speedup_same_work"] == pytest.approx(row["serial_sweep_s"] / row["parallel_s"])
    assert row["ceiling_s"] > 0
    assert row["ceiling_speedup"] == pytest.approx(row["sequential_s"] / row["ceiling_s"])
    assert row["of_ceiling"] == pytest.approx(row["speedup"] / row["ceiling_speedup"])


def test_overhead_benchmark_without_files_leaves_the_status_columns_null() -> None:
    frame = sweep_bench.overhead_benchmark(
        runs=2, workers=1, repeats=1, dt=1e-4, executor="thread", files=False
    )
    row = frame.row(0, named=True)
    assert row["files"] is False
    assert row["speedup"] == pytest.approx(row["sequential_s"] / row["parallel_s"])
    for col in ("worker_overhead_ms", "worker_solve_mean_s", "speedup_at_worker_speed", "pool_start_s"):
        assert row[col] is None, col
    assert frame.schema["pool_start_s"] == pl.Float64


def test_ceiling_gives_each_worker_of_the_kept_pool_one_batch() -> None:
    # the machine's ceiling in the benchmark: started workers, one batch of solves each
    scenes = [r.scene for r in SWEEP.expand(BASE, {"g_level": [200.0, 210.0, 220.0]})]
    wall = sweep_bench._ceiling(scenes, 2, "process")
    assert wall > 0
    pool, size = SWEEP._KEPT[0]
    assert size == 2
    # each batch is the scenes solved in turn, timed in the worker
    assert pool.submit(sweep_bench._solve_batch, scenes[:1]).result() > 0
