"""Parameter studies: ``shsph.sweep(scene, grid)`` runs the cartesian product of a grid.

``grid`` maps a field (see :data:`FIELDS`) to a list of values; the runs are
the cartesian product, in the grid's order (the last field varies fastest).
The result is a Polars frame with one row per run: ``run`` (its index in the
grid order), one column per swept field, ``status`` (``"ok"``, ``"failed"``,
or ``"interrupted"`` for a run a Ctrl-C left undone), ``error`` (the failure's
text), ``key`` (the scene's hash, :func:`scene_key`) and, for each
(material, size code) of moving particles, ``<metric>.<material>.<size_code>``
for the metrics in :data:`METRICS` (``diameter`` is the group's particle
diameter in that run). :func:`tidy` turns it into one row per (run, material,
size code).

Executors: by default a local process pool with one worker per core (spawned,
so each worker imports shsph itself), kept for the next sweep in the same
process (:func:`default_pool`: only the first sweep pays the workers'
start-up; :func:`release_pool` stops them); any :class:`concurrent.futures.Executor`
works, and ``client=`` (or ``client.get_executor()``) sends the runs to a Dask
cluster (the ``dask`` extra). Each task carries a :class:`Task` (the scene
and where to write), never a solver, and returns a small record; the history
is written by the worker.

With ``out=``, the study is a hive-partitioned dataset, one directory level
per swept field, in the grid's order::

    out/g_level=280.0/peak_temperature=3103.15/history.parquet
    out/g_level=280.0/peak_temperature=3103.15/status.json   (written last)
    out/summary.csv, out/summary.arrow                        (the frame)
    out/sweep.json                                            (the swept fields)

so ``polars.scan_parquet(out / "**/*.parquet")`` reads every history lazily,
with the swept fields as columns (each history holds them as constant
columns too, so they are there with or without ``hive_partitioning=True``).
Values are written as ``repr(float)`` or the string, percent-encoded where
not ``[A-Za-z0-9._-]``; polars decodes them back to the same floats and
strings. A field whose name is also a history column (``diameter``,
``material``, ``size_code``, ``viscosity``) is named ``param_<field>`` in the
layout and in the frame, so the history's own column is not shadowed. The
summary is Arrow IPC, not Parquet, so that the glob above matches only
histories. Every file is written under a temporary name in its directory and
then renamed.

Resume: a run whose ``status.json`` says ``ok`` with the same key (the SHA-256
of the scene's canonical JSON; the shsph version is not part of it, so an
upgrade reuses earlier results: delete ``out`` to recompute) is not run
again; missing, failed or changed runs are. A failing run is recorded with
its error and the sweep goes on. Ctrl-C cancels the runs not yet finished,
writes the summary of what finished (the others ``interrupted``) and returns
the frame with a warning, as :func:`shsph.run` does; running the same sweep
again finishes it.
"""

from __future__ import annotations

import atexit
import concurrent.futures as cf
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import re
import signal
import sys
import tempfile
import time
import tomllib
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, fields, is_dataclass, replace
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import polars as pl

from shsph.cases import PIPE_INNER_RADIUS, paper_temperature_history
from shsph.errors import InputError
from shsph.materials import ALUMINA_SOLIDUS, paper_materials
from shsph.run import _interrupt_held, run
from shsph.scene import PrescribedTemperature, Scene, Spin

__all__ = [
    "FIELDS",
    "METRICS",
    "Run",
    "Task",
    "expand",
    "load_sweep",
    "run_task",
    "scene_key",
    "sweep",
    "tidy",
]

HISTORY = "history.parquet"
STATUS = "status.json"
MANIFEST = "sweep.json"
METRICS = (
    "diameter",
    "infiltration_depth",
    "infiltration_depth_max",
    "arrest_time",
    "boundary_time",
    "peak_velocity",
)
"""Per (material, size code) columns of the summary: m, m, m, s, s, m/s."""

# columns of Result.history: a swept field with one of these names is stored as param_<name>
HISTORY_COLUMNS = frozenset(
    {
        "time", "particle", "material", "size_code", "diameter", "r", "z", "temperature", "viscosity",
        "velocity", "velocity_exact", "velocity_gradient", "displacement", "depth", "arrested",
        "at_boundary",
    }
)  # fmt: skip
KEY_SCHEMA = 1  # bump if the canonical form changes
_PAPER_NOTE = "constructed from the paper's text"


# ---------------------------------------------------------------- grid fields


def _moving(scene: Scene) -> set[str]:
    return {n for n, m in scene.materials.items() if m.viscosity is not None}


def _set_diameter(scene: Scene, v: float) -> Scene:
    moving = _moving(scene)
    return scene.replace(
        particles=tuple(replace(p, diameter=v) if p.material in moving else p for p in scene.particles)
    )


def _keep(attr: str) -> Callable[[Scene, str], Scene]:
    def apply(scene: Scene, v: str) -> Scene:
        moving = _moving(scene)
        have = sorted({getattr(p, attr) for p in scene.particles if p.material in moving})
        if v not in have:
            raise InputError(f"no moving particle has {attr} {v!r}; the scene has {have}", attr)
        return scene.replace(
            particles=tuple(p for p in scene.particles if p.material not in moving or getattr(p, attr) == v)
        )

    return apply


def _set_g_level(scene: Scene, v: float) -> Scene:
    radius = scene.spin.radius if scene.spin.radius is not None else PIPE_INNER_RADIUS
    return scene.replace(spin=Spin(g_level=v, radius=radius))


def _set_spin_radius(scene: Scene, v: float) -> Scene:
    if scene.spin.g_level is None:
        raise InputError("the scene's spin is given in rpm; spin_radius goes with g_level", "spin_radius")
    return scene.replace(spin=Spin(g_level=scene.spin.g_level, radius=v))


def _set_rpm(scene: Scene, v: float) -> Scene:
    return scene.replace(spin=Spin(rpm=v))


def _set_peak(scene: Scene, v: float) -> Scene:
    t = scene.temperature
    if not (isinstance(t, PrescribedTemperature) and t.note.startswith(_PAPER_NOTE)):
        raise InputError(
            "peak_temperature applies to the constructed paper history "
            "(shsph.cases.paper_temperature_history); this scene's temperature is another",
            "peak_temperature",
        )
    if not v > ALUMINA_SOLIDUS:
        raise InputError(
            f"the constructed history cools from the peak through the alumina solidus "
            f"({ALUMINA_SOLIDUS} K): the peak must exceed it",
            "peak_temperature",
        )
    t_end = scene.t_end if isinstance(scene.t_end, int | float) and scene.t_end > 0 else 3.0
    # as centrifugal_thermite(peak_temperature=v) builds it
    return scene.replace(temperature=paper_temperature_history(t_end=t_end, peak=v))


def _set_viscosity(scene: Scene, v: str) -> Scene:
    laws = paper_materials(v)
    mats = dict(scene.materials)
    for name, mat in laws.items():
        if name in mats and mats[name].viscosity is not None and mat.viscosity is not None:
            mats[name] = mats[name].with_viscosity(mat.viscosity)
    return scene.replace(materials=mats)


def _direct(name: str) -> Callable[[Scene, Any], Scene]:
    def apply(scene: Scene, v: Any) -> Scene:
        return scene.replace(**{name: v})

    return apply


@dataclass(frozen=True)
class _Field:
    kind: type
    apply: Callable[[Scene, Any], Scene]
    doc: str


# applied in this order, whatever the grid's order (peak_temperature last: it uses t_end)
FIELDS: dict[str, _Field] = {
    "material": _Field(str, _keep("material"), "keep only this material's moving particles"),
    "size_code": _Field(str, _keep("size_code"), "keep only this size code's moving particles"),
    "diameter": _Field(float, _set_diameter, "every moving particle's diameter (m)"),
    "viscosity": _Field(str, _set_viscosity, "viscosity parameter set: literature, paper, paper_literal"),
    "g_level": _Field(float, _set_g_level, "spin as g at the spin radius"),
    "rpm": _Field(float, _set_rpm, "spin as rev/min"),
    "spin_radius": _Field(float, _set_spin_radius, "radius (m) of g_level"),
    "gravity": _Field(float, _direct("gravity"), "radial gravity component (m/s^2)"),
    "dt": _Field(float, _direct("dt"), "time step (s)"),
    "t_end": _Field(float, _direct("t_end"), "end time (s)"),
    "output_interval": _Field(float, _direct("output_interval"), "history output interval (s)"),
    "integrator": _Field(str, _direct("integrator"), "forward_euler or exponential"),
    "kernel": _Field(str, _direct("kernel"), "revised_gaussian, cubic_spline or wendland_c2"),
    "peak_temperature": _Field(float, _set_peak, "peak (K) of the constructed paper history"),
}
"""The fields a grid may sweep: kind (float or str), how it changes a scene."""


# ---------------------------------------------------------------- the stable key


# per dataclass type, the fields its equality looks at (notes and sources are not)
_COMPARED: dict[type, tuple[str, ...]] = {}


def _compared(cls: type) -> tuple[str, ...]:
    names = _COMPARED.get(cls)
    if names is None:
        names = _COMPARED[cls] = tuple(f.name for f in fields(cls) if f.compare)
    return names


def _canonical(obj: Any) -> Any:
    kind = type(obj)
    # the common leaves first (a scene has hundreds): the same values as the general cases below
    if kind is float:
        return obj if math.isfinite(obj) else repr(obj)
    if kind is str or kind is bool or obj is None:
        return obj
    if is_dataclass(obj) and not isinstance(obj, type):
        out: dict[str, Any] = {"__type__": kind.__name__}
        for name in _compared(kind):
            out[name] = _canonical(getattr(obj, name))
        return out
    if isinstance(obj, Mapping):
        return {str(k): _canonical(obj[k]) for k in sorted(obj, key=str)}
    if isinstance(obj, np.ndarray):
        # the exact bits, little-endian, hashed (as fast as the array is long, and platform-independent)
        a = np.ascontiguousarray(obj, dtype=obj.dtype.newbyteorder("<"))
        if a.dtype.kind == "f":
            a = a + 0.0  # -0.0 and 0.0 are the same value
        digest = hashlib.sha256(a.tobytes()).hexdigest()
        return {"__ndarray__": a.dtype.str, "shape": list(a.shape), "sha256": digest}
    if isinstance(obj, list | tuple):
        if all(type(v) is float for v in obj):  # the common case (histories, tables), as below but fast
            return [v if math.isfinite(v) else repr(v) for v in obj]
        return [_canonical(v) for v in obj]
    if isinstance(obj, bool | np.bool_) or obj is None or isinstance(obj, str):
        return obj if not isinstance(obj, np.bool_) else bool(obj)
    if isinstance(obj, int | float | np.integer | np.floating):
        v = float(obj)  # 280 and 280.0 are the same scene
        return repr(v) if not math.isfinite(v) else v
    raise TypeError(f"scene_key: cannot encode {type(obj).__name__}")


def scene_key(scene: Scene) -> str:
    """SHA-256 (hex) of the scene's canonical JSON: equal scenes, equal keys.

    Floats are written exactly (``repr``), mappings sorted, arrays as their
    dtype, shape and the SHA-256 of their little-endian bytes; fields
    excluded from dataclass equality (notes, sources) are left out, and so
    is the shsph version.
    """
    doc = {"schema": KEY_SCHEMA, "scene": _canonical(scene)}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


# ---------------------------------------------------------------- expansion


@dataclass(frozen=True)
class Run:
    """One point of a sweep: its index in the grid order, the swept values
    (by column name), the scene, its key and its directory under ``out``."""

    index: int
    params: dict[str, float | str]
    scene: Scene
    key: str
    path: str


def column(name: str) -> str:
    """The column (and hive directory key) of a grid field."""
    return f"param_{name}" if name in HISTORY_COLUMNS else name


def _format(v: float | str) -> str:
    s = repr(v) if isinstance(v, float) else v
    return quote(s, safe="-_.")


def _value(key: str, j: int, v: Any) -> float | str:
    where = f"grid.{key}[{j}]"
    if FIELDS[key].kind is float:
        if isinstance(v, bool | np.bool_) or not isinstance(v, int | float | np.integer | np.floating):
            raise InputError(f"{where}: value is {v!r}; expected a number", where)
        x = float(v)
        if not math.isfinite(x):
            raise InputError(f"{where}: value is {v!r}; expected a finite number", where)
        return x
    if not isinstance(v, str) or not v:
        raise InputError(f"{where}: value is {v!r}; expected a non-empty string", where)
    return v


def _normalise(grid: Mapping[str, Any]) -> dict[str, list[float | str]]:
    if not isinstance(grid, Mapping) or len(grid) == 0:
        raise InputError("grid: give at least one field and its list of values", "grid")
    out: dict[str, list[float | str]] = {}
    for key, values in grid.items():
        if not isinstance(key, str) or key not in FIELDS:
            raise InputError(f"grid.{key}: unknown field; expected one of {sorted(FIELDS)}", f"grid.{key}")
        if isinstance(values, str | bytes | Mapping) or not isinstance(values, Iterable):
            raise InputError(f"grid.{key}: expected a list of values, got {values!r}", f"grid.{key}")
        vals = [_value(key, j, v) for j, v in enumerate(values)]
        if not vals:
            raise InputError(f"grid.{key}: the list of values is empty", f"grid.{key}")
        for j, v in enumerate(vals):
            if v in vals[:j]:
                raise InputError(
                    f"grid.{key}[{j}]: {v!r} repeats grid.{key}[{vals.index(v)}]", f"grid.{key}[{j}]"
                )
        out[key] = vals
    if "g_level" in out and "rpm" in out:
        raise InputError("grid.rpm: sweep the spin as g_level or as rpm, not both", "grid.rpm")
    return out


def _apply(base: Scene, values: Mapping[str, float | str]) -> Scene:
    scene = base
    for name in FIELDS:
        if name in values:
            scene = FIELDS[name].apply(scene, values[name])
    changes = ", ".join(f"{k} = {values[k]!r}" for k in values)
    scene = scene.replace(notes=(*scene.notes, f"sweep: {changes}"))
    scene.validate()
    return scene


def expand(scene: Scene, grid: Mapping[str, Any]) -> list[Run]:
    """The runs of a sweep, in the grid's order, each scene validated.

    Raises :class:`shsph.InputError` naming the field and value
    (``grid.dt[1] = 0.7: t_end: ...``) for an unknown field, an empty list, a
    value of the wrong kind, a repeated value, or a value the scene refuses.
    """
    grid = _normalise(grid)
    scene.validate()
    keys = list(grid)
    runs = []
    for index, combo in enumerate(itertools.product(*(grid[k] for k in keys))):
        values = dict(zip(keys, combo, strict=True))
        try:
            s = _apply(scene, values)
        except InputError as exc:
            # name the one value the base scene refuses on its own, if there is one
            for k in keys:
                try:
                    _apply(scene, {k: values[k]})
                except InputError as single:
                    j = grid[k].index(values[k])
                    raise InputError(f"grid.{k}[{j}] = {values[k]!r}: {single}", f"grid.{k}[{j}]") from exc
            raise InputError(f"grid: the run {values} is invalid: {exc}", "grid") from exc
        params = {column(k): v for k, v in values.items()}
        path = "/".join(f"{quote(column(k), safe='-_.')}={_format(v)}" for k, v in values.items())
        runs.append(Run(index, params, s, scene_key(s), path))
    return runs


# ---------------------------------------------------------------- the worker side


@dataclass(frozen=True)
class Task:
    """What a worker gets: a scene, its key, and the run's directory (absolute,
    or None to write nothing)."""

    scene: Scene
    key: str
    directory: str | None
    params: dict[str, float | str]


def _atomic(path: Path, write: Callable[[Path], object]) -> None:
    tmp: str | None = None
    try:
        with _interrupt_held():  # the file is named before Ctrl-C can strike
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            os.close(fd)
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise


def _write_json(path: Path, doc: Mapping[str, Any]) -> None:
    _atomic(path, lambda p: p.write_text(json.dumps(doc, indent=1)))


def _clear(directory: Path) -> None:
    """Before (re)running: the run is not done until its status is written."""
    (directory / STATUS).unlink(missing_ok=True)
    for stale in directory.glob(".*.tmp"):
        stale.unlink(missing_ok=True)


def _record(key: str, params: Mapping[str, float | str], status: str, error: str | None) -> dict[str, Any]:
    return {"key": key, "params": dict(params), "status": status, "error": error, "groups": []}


def _worker_init() -> None:
    # Ctrl-C is the parent's to handle: it cancels what is left and keeps what finished
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _ready() -> None:
    """A no-op submitted to each worker of the default pool to start it early."""


def run_task(task: Task) -> dict[str, Any]:
    """Run one scene; write its history and then its status (atomically) into
    ``task.directory``; return the status record. Errors are recorded, not raised."""
    t0 = time.perf_counter()
    directory = Path(task.directory) if task.directory is not None else None
    if directory is not None:
        directory.mkdir(parents=True, exist_ok=True)
        _clear(directory)
    solve = math.nan
    try:
        t1 = time.perf_counter()
        result = run(task.scene, progress=False)
        solve = time.perf_counter() - t1
        if result.partial:
            raise KeyboardInterrupt("the run was interrupted")
        diam = {(p.material, p.size_code): p.diameter for p in task.scene.particles}
        groups = [
            {**row, "diameter": diam[(row["material"], row["size_code"])]}
            for row in result.summary.to_dicts()
        ]
        if directory is not None:
            # the swept values as columns too: the glob reads them with or without hive_partitioning
            history = result.history.select(
                *[
                    pl.lit(v, dtype=pl.Float64 if isinstance(v, float) else pl.String).alias(c)
                    for c, v in task.params.items()
                ],
                pl.all(),
            )
            _atomic(directory / HISTORY, history.write_parquet)
        rec = _record(task.key, task.params, "ok", None)
        rec["groups"] = groups
        rec["steps"] = int(result.diagnostics["steps"])
    except (Exception, KeyboardInterrupt) as exc:
        rec = _record(task.key, task.params, "failed", f"{type(exc).__name__}: {exc}")
        if directory is not None:
            (directory / HISTORY).unlink(missing_ok=True)
    rec["solve_time"] = solve
    rec["pid"] = os.getpid()
    rec["finished"] = time.time()
    rec["task_time"] = time.perf_counter() - t0
    if directory is not None:
        _write_json(directory / STATUS, rec)
    return rec


# ---------------------------------------------------------------- the driver


class _Bar:
    def __init__(self, enabled: bool, total: int) -> None:
        self.enabled = enabled
        self.total = total
        self.t0 = time.perf_counter()

    def update(self, done: int, failed: int, reused: int) -> None:
        if not self.enabled:
            return
        frac = done / max(1, self.total)
        extra = "".join(
            [f", {reused} already done" if reused else "", f", {failed} failed" if failed else ""]
        )
        print(
            f"\r[{'#' * int(30 * frac):<30}] {done}/{self.total} runs{extra}  "
            f"{time.perf_counter() - self.t0:.1f} s",
            end="",
            file=sys.stderr,
            flush=True,
        )

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr)


def _frame(
    runs: Sequence[Run], records: Sequence[dict[str, Any] | None], kinds: Mapping[str, type]
) -> pl.DataFrame:
    groups = sorted({(g["material"], g["size_code"]) for r in records if r for g in r["groups"]})
    schema: dict[str, Any] = {"run": pl.Int64}
    data: dict[str, list[Any]] = {"run": [r.index for r in runs]}
    for col, kind in kinds.items():
        schema[col] = pl.Float64 if kind is float else pl.String
        data[col] = [r.params[col] for r in runs]
    for col in ("status", "error", "key"):
        schema[col] = pl.String
    data["status"] = [rec["status"] if rec else "interrupted" for rec in records]
    data["error"] = [rec["error"] if rec else None for rec in records]
    data["key"] = [r.key for r in runs]
    for m, c in groups:
        for metric in METRICS:
            col = f"{metric}.{m}.{c}"
            schema[col] = pl.Float64
            vals: list[Any] = []
            for rec in records:
                row = (
                    next((g for g in rec["groups"] if (g["material"], g["size_code"]) == (m, c)), None)
                    if rec
                    else None
                )
                vals.append(None if row is None else row[metric])
            data[col] = vals
    return pl.DataFrame(data, schema=schema)


def _read_status(directory: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads((directory / STATUS).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def _done(directory: Path, key: str) -> dict[str, Any] | None:
    """The status of a finished run with this key, or None."""
    st = _read_status(directory)
    if st and st.get("key") == key and st.get("status") == "ok" and (directory / HISTORY).exists():
        return st
    return None


def _manifest(out: Path, grid: Mapping[str, Sequence[Any]]) -> None:
    cols = [column(k) for k in grid]
    path = out / MANIFEST
    if path.exists():
        try:
            old = json.loads(path.read_text()).get("columns")
        except (OSError, ValueError, AttributeError):
            old = None
        if old is not None and old != cols:
            raise InputError(
                f"out: {out} holds a sweep over {old}; this one sweeps {cols} "
                "(a hive layout has one depth): use another directory",
                "out",
            )
    doc = {"columns": cols, "fields": list(grid), "kinds": {column(k): FIELDS[k].kind.__name__ for k in grid}}
    _write_json(path, doc)


def write_summary(frame: pl.DataFrame, out: str | Path) -> list[Path]:
    """Write ``summary.csv`` and ``summary.arrow`` (Arrow IPC) into ``out``, atomically."""
    out = Path(out)
    _atomic(out / "summary.arrow", frame.write_ipc)
    _atomic(out / "summary.csv", frame.write_csv)
    return [out / "summary.csv", out / "summary.arrow"]


def _stop_pool(pool: cf.ProcessPoolExecutor) -> None:
    """Cancel what is queued and stop the running workers (their files are
    written under temporary names: nothing half-written is left visible)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=5)


def local_pool(workers: int | None = None) -> cf.ProcessPoolExecutor:
    """The default executor: ``workers`` (default one per core) spawned
    processes that leave Ctrl-C to the parent, each with its share of the
    cores for the solver's and polars' threads (``RAYON_NUM_THREADS`` and
    ``POLARS_MAX_THREADS``, unless set). The workers are started at once, so
    their start-up overlaps whatever the caller does next."""
    cores = os.cpu_count() or 1
    n = max(1, workers if workers is not None else cores)
    share = str(max(1, cores // n))
    pool = cf.ProcessPoolExecutor(
        max_workers=n, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init
    )
    # the cores shared out between the workers (results are the same for any
    # thread count; a worker writing its Parquet on every core would slow the
    # others' solves). Polars sizes its thread pool when imported, which a
    # worker does before its initializer runs: the variables must be in the
    # environment it is spawned with.
    names = ("RAYON_NUM_THREADS", "POLARS_MAX_THREADS")
    saved = {k: os.environ.get(k) for k in names}
    try:
        for k in names:
            os.environ.setdefault(k, share)
        for _ in range(n):  # each submit to a pool short of workers spawns one
            pool.submit(_ready)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return pool


# the default pool kept between sweeps, and its worker count
_KEPT: list[tuple[cf.ProcessPoolExecutor, int]] = []


def default_pool(workers: int | None = None, runs: int | None = None) -> cf.ProcessPoolExecutor:
    """The default executor of :func:`sweep`: a :func:`local_pool` of
    ``workers`` (default one per core; no more than ``runs``), kept for the
    next sweep in this process, so that only the first sweep pays the
    workers' start-up (~0.5 s of CPU each: spawning, importing shsph, numpy
    and polars), as joblib's reusable executor does. The kept pool is reused
    when its size lies between what this sweep needs and ``workers``, and
    replaced when it is broken (a worker died) or shut down. Its idle workers
    hold ~100 MB each until :func:`release_pool` or the interpreter's exit.
    A sweep interrupted by Ctrl-C stops them (the next one starts anew)."""
    want = max(1, workers if workers is not None else (os.cpu_count() or 1))
    need = max(1, min(want, runs)) if runs is not None else want
    if _KEPT:
        pool, size = _KEPT[0]
        alive = not getattr(pool, "_broken", False) and not getattr(pool, "_shutdown_thread", False)
        if alive and need <= size <= want:
            return pool
        release_pool()
    pool = local_pool(need)
    _KEPT.append((pool, need))
    return pool


def release_pool() -> None:
    """Stop the workers of the kept default pool (see :func:`default_pool`);
    a later sweep starts new ones. Harmless when there is none."""
    while _KEPT:
        pool, _ = _KEPT.pop()
        pool.shutdown(wait=False, cancel_futures=True)


# drop the kept pool while the interpreter is still whole (collected during
# its teardown, the pool's own clean-up would fail noisily)
atexit.register(release_pool)


def _forget(pool: cf.Executor | None) -> None:
    """Drop ``pool`` from the kept slot (it was stopped or broke)."""
    _KEPT[:] = [k for k in _KEPT if k[0] is not pool]


def sweep(
    scene: Scene,
    grid: Mapping[str, Sequence[Any]],
    executor: cf.Executor | None = None,
    out: str | Path | None = None,
    *,
    client: Any = None,
    workers: int | None = None,
    progress: bool | None = None,
) -> pl.DataFrame:
    """Run the cartesian product of ``grid`` over ``scene``; one row per run.

    ``executor``: any :class:`concurrent.futures.Executor` (default: a local
    pool of ``workers`` processes, one per core, kept for the next sweep:
    :func:`default_pool`). ``client``: a
    ``dask.distributed.Client``, used through ``client.get_executor()``.
    ``out``: write each run's history and status there (hive layout) and the
    summary beside them, and skip the runs already finished (see the module
    docstring). ``progress=None`` shows a bar on a terminal.
    """
    early: cf.ProcessPoolExecutor | None = None
    if executor is None and client is None:
        # start the default pool's workers now: their spawn and imports overlap the expansion
        try:
            upper = math.prod(len(v) for v in grid.values())
        except TypeError:
            upper = 1  # a malformed grid: expand() names the field
        early = default_pool(workers, upper)
    runs = expand(scene, grid)  # a bad grid leaves the kept pool as it is
    kinds = {column(k): FIELDS[k].kind for k in grid}
    root = Path(out).resolve() if out is not None else None
    records: list[dict[str, Any] | None] = [None] * len(runs)
    todo: list[Run] = []
    if root is not None:
        root.mkdir(parents=True, exist_ok=True)
        _manifest(root, grid)
        for r in runs:
            st = _done(root / r.path, r.key)
            if st is not None:
                records[r.index] = st
            else:
                todo.append(r)
                # not done: nothing of it stays visible until the run rewrites it
                if (root / r.path).is_dir():
                    _clear(root / r.path)
                    (root / r.path / HISTORY).unlink(missing_ok=True)
    else:
        todo = list(runs)
    reused = len(runs) - len(todo)
    if client is not None and executor is None:
        executor = client.get_executor()
    own = executor is None and bool(todo)
    pool: cf.Executor | None = early if own else executor  # (nothing left to run: the kept pool waits)
    show = progress if progress is not None else sys.stderr.isatty()
    bar = _Bar(bool(show), len(runs))
    failed = 0
    done = reused
    interrupted = False
    futures: dict[cf.Future[dict[str, Any]], Run] = {}
    bar.update(done, failed, reused)
    try:
        assert pool is not None or not todo
        for r in todo:
            directory = None if root is None else str(root / r.path)
            futures[pool.submit(run_task, Task(r.scene, r.key, directory, r.params))] = r  # type: ignore[union-attr]
        for fut in cf.as_completed(futures):
            r = futures[fut]
            try:
                rec = fut.result()
            except Exception as exc:  # the executor's failure (a worker died ...): recorded, not fatal
                salvaged = None if root is None else _done(root / r.path, r.key)
                if salvaged is not None:  # the worker finished and wrote it; only its answer was lost
                    rec = salvaged
                else:
                    rec = _record(r.key, r.params, "failed", f"{type(exc).__name__}: {exc}")
                    if root is not None:
                        d = root / r.path
                        d.mkdir(parents=True, exist_ok=True)
                        _clear(d)  # what a killed worker may have left
                        (d / HISTORY).unlink(missing_ok=True)
                        _write_json(d / STATUS, rec)
            records[r.index] = rec
            failed += rec["status"] != "ok"
            done += 1
            bar.update(done, failed, reused)
    except KeyboardInterrupt:
        interrupted = True
        for fut in futures:
            fut.cancel()
    finally:
        bar.close()
        if own and isinstance(pool, cf.ProcessPoolExecutor):
            if interrupted:
                _stop_pool(pool)
                _forget(pool)
            elif getattr(pool, "_broken", False):
                pool.shutdown(wait=False)  # a worker died: the next sweep starts a new pool
                _forget(pool)
            # else: kept, idle, for the next sweep (every result is in: its
            # files were written before its future resolved)
    frame = _frame(runs, records, kinds)
    if root is not None:
        write_summary(frame, root)
    if interrupted:
        left = sum(rec is None for rec in records)
        warnings.warn(
            f"sweep interrupted: {len(runs) - left} of {len(runs)} runs finished, {left} not run; "
            "run the same sweep again to finish it",
            RuntimeWarning,
            stacklevel=2,
        )
    return frame


# ---------------------------------------------------------------- helpers


def tidy(frame: pl.DataFrame) -> pl.DataFrame:
    """One row per (run, material, size_code) of a sweep frame, with the
    :data:`METRICS` as columns (groups a run does not have are left out)."""
    head = [c for c in frame.columns if "." not in c]
    pairs: list[tuple[str, str]] = []
    for c in frame.columns:
        if c.startswith("diameter."):
            m, _, code = c[len("diameter.") :].rpartition(".")
            pairs.append((m, code))
    parts = [
        frame.select(
            *head,
            pl.lit(m).alias("material"),
            pl.lit(code).alias("size_code"),
            *[pl.col(f"{metric}.{m}.{code}").alias(metric) for metric in METRICS],
        )
        for m, code in pairs
    ]
    if not parts:
        schema: dict[str, Any] = dict(frame.select(head).schema)
        schema.update({"material": pl.String, "size_code": pl.String}, **dict.fromkeys(METRICS, pl.Float64))
        return pl.DataFrame(schema=schema)
    return (
        pl.concat(parts)
        .filter(~pl.all_horizontal(pl.col(METRICS).is_null()))
        .sort("run", "material", "size_code")
    )


def _grid_line(text: str, key: str | None) -> str:
    lines = text.splitlines()
    in_grid = False
    for n, line in enumerate(lines, start=1):
        header = re.match(r"\s*\[\s*([^\]]+?)\s*\]", line)
        if header:
            in_grid = header.group(1) == "grid"
            if in_grid and key is None:
                return f"line {n}"
            continue
        if in_grid and key is not None and re.match(rf"\s*{re.escape(key)}\s*=", line):
            return f"line {n}"
    return "line ?"


def load_sweep(path: str | Path) -> tuple[Scene, dict[str, list[Any]]]:
    """Read SWEEP.toml: a case (the ``shsph run`` schema) plus a ``[grid]`` table.

    Returns the base scene and the grid, both checked (every run's scene is
    built and validated); errors name the key and its line.
    """
    from shsph.config import scene_from_toml

    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc})", str(p)) from exc
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{p.name}: malformed TOML: {exc}", p.name) from exc
    grid = doc.get("grid")
    if not isinstance(grid, dict):
        raise InputError(
            f"grid: {p.name} needs a [grid] table mapping fields to lists of values "
            f"(fields: {sorted(FIELDS)})",
            "grid",
        )
    scene = scene_from_toml(text, source=p.name, base_dir=p.parent, ignore=("grid",))
    try:
        expand(scene, grid)
    except InputError as exc:
        m = re.match(r"grid\.(\w+)", exc.field)
        raise InputError(
            f"{exc} ({p.name} {_grid_line(text, m.group(1) if m else None)})", exc.field
        ) from exc
    return scene, grid
