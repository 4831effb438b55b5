"""Ctrl-C (SIGINT) during ``shsph paper``: it stops within a second, exits 130,
and leaves complete, valid outputs marked partial; --resume finishes the run."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import polars as pl
import pytest

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")


def _default_sigint() -> None:
    # a child of a shell's background job inherits SIGINT ignored: restore it
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "shsph", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint,
    )  # fmt: skip


def _wait_running(proc: subprocess.Popen[str]) -> list[str]:
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if line.startswith("running "):
            return lines
    raise AssertionError(f"never started: {lines} {proc.stderr.read() if proc.stderr else ''}")


@pytest.mark.slow
def test_sigint_stops_paper_within_a_second(tmp_path):
    out = tmp_path / "out"
    # 60 s of simulated time at 1 us: ~20 s of solving, far longer than the test waits
    args = ["paper", "--out", str(out), "--t-end", "60", "--no-figures", "--checkpoint-every", "500000"]
    proc = _start(args)
    _wait_running(proc)
    time.sleep(1.5)
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=30)
    elapsed = time.perf_counter() - t0
    assert proc.returncode == 130, stderr
    # the solver stops within ~50 ms; writing history, summary and checkpoint
    # (11 MB, fsync'd) and exiting take the rest (measured 0.5 s on a 2-core VM)
    assert elapsed < 1.5, elapsed
    print(f"exited {elapsed:.2f} s after SIGINT")
    assert "interrupted at step" in stderr
    assert "Traceback" not in stderr
    hist = pl.read_parquet(out / "history.parquet")
    meta = pl.read_parquet_metadata(out / "history.parquet")
    assert meta["shsph.partial"] == "true"
    steps = int(meta["shsph.steps"])
    assert 0 < steps < 60_000_000
    # complete outputs: every particle at every recorded time, up to the last output
    times = hist["time"].unique().sort()
    assert hist.height == 29 * times.len()
    assert times.max() <= steps * 1e-6 + 1e-12
    assert hist.group_by("time").len()["len"].unique().to_list() == [29]
    summary = pl.read_csv(out / "summary.csv")
    assert summary["partial"].to_list() == [True] * 6
    assert not list(out.glob(".shsph-*"))
    assert not list(out.glob(".*.tmp"))
    assert (out / "checkpoint.npz").exists()


@pytest.mark.slow
def test_cli_resume_finishes_bit_for_bit(tmp_path):
    out, ref = tmp_path / "out", tmp_path / "ref"
    common = ["--t-end", "6", "--no-figures"]
    proc = _start(["paper", "--out", str(out), *common, "--checkpoint-every", "200000"])
    _wait_running(proc)
    time.sleep(0.8)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=30)
    if proc.returncode == 0:
        pytest.skip("the run finished before the signal (machine too fast for this case)")
    assert proc.returncode == 130, stderr
    done = subprocess.run(
        [sys.executable, "-m", "shsph", "paper", "--out", str(out), *common, "--resume"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    whole = subprocess.run(
        [sys.executable, "-m", "shsph", "paper", "--out", str(ref), *common],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert whole.returncode == 0, whole.stderr
    a = pl.read_parquet(out / "history.parquet")
    b = pl.read_parquet(ref / "history.parquet")
    assert a.height == b.height == 6001 * 29
    for name in ("r", "velocity", "temperature"):
        assert np.array_equal(a[name].to_numpy().view(np.uint64), b[name].to_numpy().view(np.uint64)), name
    assert pl.read_parquet_metadata(out / "history.parquet")["shsph.partial"] == "false"


def test_bad_checkpoint_every_option(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "shsph", "paper", "--out", str(tmp_path), "--checkpoint-every", "soon"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert res.returncode == 2
    assert "--checkpoint-every: 'soon'" in res.stderr


_SECOND_THREAD = """
import threading, time
import numpy as np
from shsph.heat import HeatProblem, lattice
pts = lattice(0.0, 1.0, 0.0, 1.0, 1 / 250)
solver = HeatProblem(pts, 1.2 / 250, 1.0, 1.0, 1.0, 300.0).solver()
dt = 0.5 * solver.stability()["stable_dt_explicit"]
worker = threading.Thread(target=lambda: solver.advance(1500, dt))
worker.start()
time.sleep(0.2)
# the solver is busy in the other thread (GIL released): these wait for it
temperature = solver.temperature()
state = solver.state()
worker.join()
assert state[1] == 1500 and len(temperature) == len(pts)
print("ok")
"""


def test_a_second_thread_waits_for_a_busy_solver_without_deadlock():
    # the waiting thread must not hold the GIL while it waits for the solver's
    # lock, or the stepping thread could never take the GIL back to return
    out = subprocess.run(
        [sys.executable, "-c", _SECOND_THREAD], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
