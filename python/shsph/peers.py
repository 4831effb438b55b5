"""Peer codes on shsph's validation problems, for ``shsph bench speed``.

:func:`pysph_sin_sin` runs the planar sin-sin heat problem of
:func:`shsph.validation.sin_sin` (same lattice, h = 1.2 dx, Dirichlet
particles within dx/2 of the boundary, t_end = 0.05) in PySPH with the
standard SPH (Brookshaw / Cleary-Monaghan) conduction Laplacian and forward
Euler at 0.9 of its stable step; the PySPH side is the script
``_pysph_case.py`` next to this module (its docstring has the exact
formulation). It runs in a subprocess with the interpreter that has PySPH,
one process per (resolution, threads) with ``OMP_NUM_THREADS`` set, and
reports its time and its error. A missing or broken PySPH is not an error:
the frame comes back empty (or with the failure in ``status``) and the reason
is printed.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import polars as pl

__all__ = ["PYSPH_COLUMNS", "pysph_python", "pysph_sin_sin"]

_SCRIPT = Path(__file__).with_name("_pysph_case.py")
_MARKER = "SHSPH_PYSPH_RESULT "

#: columns of :func:`pysph_sin_sin`; ``updates_per_s`` is free particles x steps / wall_time
PYSPH_COLUMNS: dict[str, type[pl.DataType]] = {
    "code": pl.String,
    "resolution": pl.Int64,
    "n": pl.Int64,
    "threads": pl.Int64,
    "dt": pl.Float64,
    "steps": pl.Int64,
    "wall_time": pl.Float64,
    "compile_time": pl.Float64,
    "error_l2": pl.Float64,
    "updates_per_s": pl.Float64,
    "status": pl.String,
}


def _say(message: str) -> None:
    print(f"pysph: {message}", file=sys.stderr, flush=True)


def _frame(rows: list[dict[str, Any]]) -> pl.DataFrame:
    cols = {name: [row.get(name) for row in rows] for name in PYSPH_COLUMNS}
    return pl.DataFrame(cols, schema=PYSPH_COLUMNS)


def _parse_result(stdout: str) -> dict[str, Any] | None:
    """The JSON object on the last line of ``stdout`` that starts with the marker, or None."""
    for line in reversed(stdout.splitlines()):
        if line.startswith(_MARKER):
            try:
                value = json.loads(line[len(_MARKER) :])
            except json.JSONDecodeError:
                return None
            return value if isinstance(value, dict) else None
    return None


def _tail(text: str, lines: int = 15) -> str:
    return "\n".join(text.strip().splitlines()[-lines:])


def _works(python: str) -> str | None:
    """None when ``python`` imports PySPH, else why not."""
    try:
        proc = subprocess.run(
            [python, "-c", "import pysph, pysph.base.nnps, compyle, numpy"],
            capture_output=True, text=True, timeout=120, check=False,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError) as e:
        return f"cannot run {python!r}: {e}"
    if proc.returncode != 0:
        return f"{python!r} cannot import PySPH:\n{_tail(proc.stderr)}"
    return None


def pysph_python(python: str | None = None) -> tuple[str | None, str]:
    """The interpreter to run PySPH with and why: ``python`` if given, else
    ``$SHSPH_PYSPH_PYTHON``, else this interpreter if it imports pysph.
    Returns (None, reason) when none works."""
    if python is None:
        python = os.environ.get("SHSPH_PYSPH_PYTHON") or None
    if python is None:
        if importlib.util.find_spec("pysph") is None:
            return None, (
                "PySPH is not installed here (pip install pysph) and neither python= nor "
                "SHSPH_PYSPH_PYTHON names an interpreter that has it"
            )
        python = sys.executable
    why = _works(python)
    return (None, why) if why is not None else (python, "ok")


def _run_one(
    python: str,
    resolution: int,
    threads: int,
    t_end: float,
    kernel: str,
    timeout: float | None,
    wait_policy: str | None = "passive",
) -> dict[str, Any]:
    cmd = [python, str(_SCRIPT), "--resolution", str(resolution), "--threads", str(threads),
           "--t-end", repr(t_end), "--kernel", kernel]  # fmt: skip
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    if wait_policy is not None:
        env.setdefault("OMP_WAIT_POLICY", wait_policy)
    base: dict[str, Any] = {"code": "pysph", "resolution": resolution, "threads": threads}
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return base | {"status": f"error: timed out after {timeout} s"}
    except (OSError, subprocess.SubprocessError) as e:
        return base | {"status": f"error: {e}"}
    result = _parse_result(proc.stdout)
    if result is None:
        return base | {"status": f"error: exit {proc.returncode}, no result:\n{_tail(proc.stderr)}"}
    if result.get("status") != "ok":
        _say(f"resolution {resolution}, {threads} thread(s) failed:\n{_tail(proc.stderr)}")
    return base | result


def pysph_sin_sin(
    resolutions: tuple[int, ...] = (25, 50, 100, 200),
    threads: tuple[int, ...] = (1, 2),
    python: str | None = None,
    t_end: float = 0.05,
    *,
    kernel: str = "cubic",
    timeout: float | None = None,
    wait_policy: str | None = "passive",
) -> pl.DataFrame:
    """PySPH on the planar sin-sin heat problem, one row per (resolution, threads).

    Columns (:data:`PYSPH_COLUMNS`): code ("pysph"), resolution (cells per
    unit length), n (particles, fixed ones included), threads
    (``OMP_NUM_THREADS``; OpenMP is off for 1), dt, steps, wall_time (s, the
    stepping only), compile_time (s: code generation, Cython compile or
    loading PySPH's cached module, arrays and neighbour search), error_l2
    (over the free particles at t_end), updates_per_s (free particles x steps
    / wall_time), status ("ok" or the error). ``python``: the interpreter
    with PySPH (see :func:`pysph_python`); without a working one the frame is
    empty and the reason is printed. ``kernel``: "cubic" (PySPH's
    CubicSpline), "quintic", "gaussian" or "wendland"; ``timeout``: seconds
    per run. ``wait_policy``: ``OMP_WAIT_POLICY`` for the runs unless the
    environment sets it ("passive": idle OpenMP threads sleep rather than
    spin, which on a shared or oversubscribed machine keeps a descheduled
    thread from stalling every parallel loop (5x slower 2-thread runs seen
    here with "active"); None leaves OpenMP's default).
    """
    exe, why = pysph_python(python)
    if exe is None:
        _say(f"skipped: {why}")
        return _frame([])
    rows = []
    for n in resolutions:
        for t in threads:
            row = _run_one(exe, int(n), int(t), float(t_end), kernel, timeout, wait_policy)
            if row.get("status") != "ok":
                _say(f"resolution {n}, {t} thread(s): {row.get('status')}")
            rows.append(row)
    return _frame(rows)
