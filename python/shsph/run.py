"""``shsph.run(scene)``: Scene -> Rust plan -> chunked run -> columns -> Polars."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import secrets
import shutil
import signal
import struct
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from shsph import _core
from shsph.errors import InputError
from shsph.heat import SolvedTemperature
from shsph.scene import PrescribedTemperature, Scene

__all__ = ["Result", "run"]

CHUNKS = 200  # progress updates per run (at most)
CHUNK_SECONDS = 0.05  # and at most this long between Ctrl-C checks
CHECKPOINT_FORMAT = 1


@dataclass
class Result:
    """The outcome of :func:`run`.

    Attributes
    ----------
    history : polars.DataFrame
        One row per (output time, particle): time (s), particle, material,
        size_code, diameter (m), r, z (m), temperature (K), viscosity (Pa s;
        null for solids), velocity (MSPH, eq. 10, m/s), velocity_exact (eq. 7
        at the particle), velocity_gradient (MSPH dV/dr, eq. 11, 1/s),
        displacement (r - r0, m), depth (infiltration below the pellet
        surface, m), arrested (below the solidus), at_boundary (stopped at
        the pellet bottom).
    summary : polars.DataFrame
        One row per (material, size_code) of moving particles:
        infiltration_depth (mean final depth, m), infiltration_depth_max,
        arrest_time (s, when the material fell below its solidus; null if
        never), boundary_time (first reaching the pellet bottom; null if
        never), peak_velocity (m/s), particles.
    diagnostics : dict
        steps, dt, wall_time (s), rebuilds, partial, notes, and ``particles``:
        a frame of neighbours, condition_number and order_used per particle.
    partial : bool
        True when the run was interrupted (Ctrl-C); the history ends at the
        last completed output. :meth:`write` marks the files too: a
        ``partial`` column in summary.csv and ``shsph.partial`` in the
        key-value metadata of history.parquet.
    """

    scene: Scene
    history: pl.DataFrame
    summary: pl.DataFrame
    diagnostics: dict[str, Any] = field(default_factory=dict)
    partial: bool = False

    def write(self, directory: str | Path, figures: bool = True) -> list[Path]:
        """Write history.parquet, summary.csv and (with matplotlib) the figures.

        Each file is written under a temporary name, then renamed: a reader
        never sees a half-written file.
        """
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        tmp: Path | None = None
        written = []
        from shsph import __version__

        meta = {
            "shsph.partial": "true" if self.partial else "false",
            "shsph.steps": str(self.diagnostics.get("steps", "")),
            "shsph.version": __version__,
        }
        try:
            with _interrupt_held():  # the directory is named before Ctrl-C can strike
                tmp = Path(tempfile.mkdtemp(prefix=".shsph-", dir=out))
            self.history.write_parquet(tmp / "history.parquet", metadata=meta)
            self.summary.with_columns(partial=pl.lit(self.partial)).write_csv(tmp / "summary.csv")
            names = ["history.parquet", "summary.csv"]
            if figures:
                from shsph import plot

                names += plot.write_figures(self, tmp)
            for name in names:
                os.replace(tmp / name, out / name)
                written.append(out / name)
        finally:
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)
        return written


def _plan(scene: Scene) -> dict[str, Any]:
    """The arrays the Rust core takes (only what the scene needs)."""
    names = sorted(scene.materials)
    index = {n: k for k, n in enumerate(names)}
    groups: dict[tuple[str, str], int] = {}
    mats = [scene.materials[n] for n in names]
    law = [m.viscosity for m in mats]
    # a solved temperature needs no history: a placeholder the core ignores
    history = (
        scene.temperature
        if isinstance(scene.temperature, PrescribedTemperature)
        else PrescribedTemperature(np.array([0.0]), np.array([1.0]))
    )
    return {
        "r": np.array([p.r for p in scene.particles], dtype=np.float64),
        "z": np.array([p.z for p in scene.particles], dtype=np.float64),
        "diameter": np.array([p.diameter for p in scene.particles], dtype=np.float64),
        "h": np.array([p.h for p in scene.particles], dtype=np.float64),
        "material": [index[p.material] for p in scene.particles],
        "group": [groups.setdefault((p.material, p.size_code), len(groups)) for p in scene.particles],
        "rho_particle": [m.rho_particle for m in mats],
        "rho_melt": [m.rho_melt for m in mats],
        "solidus": [m.solidus for m in mats],
        "law_form": ["none" if v is None else v.form for v in law],
        "law_eta": [1.0 if v is None else v.eta for v in law],
        "law_t_ref": [1.0 if v is None or math.isnan(v.t_ref) else v.t_ref for v in law],
        "law_activation": [0.0 if v is None else v.activation_energy for v in law],
        "omega": scene.spin.omega,
        "gravity": scene.gravity,
        "r_stop": scene.pellet.r_outer,
        "dt": scene.dt,
        "steps": scene.steps,
        "output_every": scene.output_every,
        "integrator": scene.integrator,
        "history_time": np.ascontiguousarray(history.time, dtype=np.float64),
        "history_temperature": np.ascontiguousarray(history.temperature, dtype=np.float64),
        "kernel": scene.kernel,
    }


class _Progress:
    def __init__(self, enabled: bool, total: int) -> None:
        self.enabled = enabled
        self.total = total
        self.t0 = time.perf_counter()

    def update(self, done: int, t: float) -> None:
        if not self.enabled:
            return
        frac = done / self.total
        bar = "#" * int(30 * frac)
        print(
            f"\r[{bar:<30}] {100 * frac:5.1f}%  t = {t:.3f} s  {time.perf_counter() - self.t0:.1f} s",
            end="",
            file=sys.stderr,
            flush=True,
        )

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr)


def run(
    scene: Scene,
    progress: bool | None = None,
    *,
    checkpoint: str | os.PathLike[str] | None = None,
    checkpoint_every: int | float | None = None,
    resume: bool = False,
    threads: int | None = None,
) -> Result:
    """Run a scene; see :class:`Result`.

    ``progress=None`` shows a progress bar on a terminal when the run has more
    than 200,000 steps. Ctrl-C stops the run between chunks (each at most
    ~50 ms of solving) and returns the history up to the last completed
    output, marked ``partial`` (with a RuntimeWarning).

    Long runs (keyword-only):

    checkpoint : path, optional
        A checkpoint file (NumPy ``.npz``, no pickles) holding the run's whole
        state: positions, arrest flags, the stencils' build positions, the
        heat solver's temperature, conversion and energy counters (solved
        temperature), and the history so far. It is written atomically
        (temporary name in the same directory, then ``os.replace``) every
        ``checkpoint_every``, when the run is interrupted, and when it finishes.
    checkpoint_every : int or float, optional
        An ``int``: every that many steps (at exact multiples of it); a
        ``float``: every that many seconds of wall time. ``None``: only on
        interrupt and at the end. Needs ``checkpoint``.
    resume : bool
        Continue from ``checkpoint`` if the file exists (from step 0 if it
        does not). The history is bit for bit that of an uninterrupted run.
        The checkpoint must come from the same scene (a hash of every input of
        the run, field by field) and the same shsph version: otherwise
        :class:`shsph.InputError` naming the field that differs.
    threads : int, optional
        Worker threads (default: ``RAYON_NUM_THREADS`` when set, else all cores);
        results are identical for any count. A scene of fewer than 4096
        particles (moving ones and thermal cloud together) runs on the
        calling thread whatever the count.
    """
    if checkpoint is None:
        for name, given in (("checkpoint_every", checkpoint_every is not None), ("resume", resume)):
            if given:
                raise InputError(f"{name}: needs checkpoint=PATH (where the checkpoint file lives)", name)
    every_steps, every_seconds = _checkpoint_interval(checkpoint_every)
    if not isinstance(resume, bool):
        raise InputError(f"resume: expected True or False, got {resume!r}", "resume")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise InputError(f"threads: expected a positive integer, got {threads!r}", "threads")
    scene.validate()
    plan = _plan(scene)
    t0 = time.perf_counter()
    heat_problem = None
    if isinstance(scene.temperature, SolvedTemperature):
        heat_problem = scene.temperature.problem
        heat = heat_problem.solver()
        # the stability check before marching (raises UnstableOperatorError)
        stable = heat.stability()["stable_dt_explicit"]
        dt_heat = scene.temperature.heat_dt or 0.9 * stable
        if dt_heat > stable:
            raise InputError(
                f"temperature.heat_dt: {dt_heat:e} s exceeds the explicit stability limit {stable:e} s",
                "temperature.heat_dt",
            )
        plan["heat"] = heat
        plan["heat_initial_energy"] = heat.state()[2]
        # a nearly inert cloud has a huge (or no) stability limit: more than the
        # run's steps between heat steps means none at all
        ratio = min(dt_heat / scene.dt, scene.steps + 1.0)
        plan["heat_every"] = max(1, int(ratio))
        if plan["heat_every"] * scene.dt > stable:
            # the heat solver steps a whole number of scene steps: one is already too long
            raise InputError(
                f"dt: the scene's step {scene.dt:e} s exceeds the thermal cloud's explicit stability "
                f"limit {stable:e} s (the heat balance is stepped every scene step at least); use "
                f"dt <= {stable:e} s, or a coarser thermal cloud (larger h) or smaller conductivity",
                "dt",
            )
    path = None if checkpoint is None else Path(checkpoint)
    fingerprint = _fingerprint(scene, plan)
    saved = None
    if path is not None and resume and path.exists():
        saved = _read_checkpoint(path, fingerprint)
        if heat_problem is not None:
            saved_heat = saved["heat"]
            if not (isinstance(saved_heat, dict) and {"temperature", "conversion"} <= set(saved_heat)):
                raise InputError(f"checkpoint: {str(path)!r} holds no heat solver state", "checkpoint")
            # the solver restarts from the saved fields (its operator depends on the cloud only)
            plan["heat"] = dataclasses.replace(
                heat_problem, initial=saved_heat["temperature"], conversion=saved_heat["conversion"]
            ).solver()
    core_args = {k: v for k, v in plan.items() if k != "heat_initial_energy"}
    sim = _core.Simulation(**core_args, threads=threads)
    resumed_from = 0
    if saved is not None:
        sim.set_state(saved)
        resumed_from = sim.step
    steps = sim.steps
    base_chunk = max(1, math.ceil(steps / CHUNKS))
    chunk = min(base_chunk, 1000)
    show = progress if progress is not None else (steps > 200_000 and sys.stderr.isatty())
    bar = _Progress(bool(show), steps)
    partial = False
    last_saved = time.perf_counter()
    try:
        done = sim.step >= steps
        while not done:
            n = chunk
            if every_steps is not None:
                n = min(n, every_steps - sim.step % every_steps)
            tc = time.perf_counter()
            done = sim.advance(n)
            spent = time.perf_counter() - tc
            # keep each chunk short, so that Ctrl-C is answered at once
            per_step = spent / n
            chunk = max(1, min(base_chunk, int(CHUNK_SECONDS / per_step) if per_step > 0 else base_chunk))
            bar.update(sim.step, sim.step * scene.dt)
            if path is not None and not done:
                due_steps = every_steps is not None and sim.step % every_steps == 0
                due_time = every_seconds is not None and time.perf_counter() - last_saved >= every_seconds
                if due_steps or due_time:
                    _write_checkpoint(path, sim, fingerprint)
                    last_saved = time.perf_counter()
        bar.update(sim.step, sim.step * scene.dt)
    except KeyboardInterrupt:
        partial = True
    finally:
        bar.close()
    if path is not None:
        # at the end, or where Ctrl-C stopped it: resume continues from here
        _write_checkpoint(path, sim, fingerprint)
    wall = time.perf_counter() - t0
    if partial:
        warnings.warn(
            f"run interrupted at step {sim.step} of {steps}: the history is partial",
            RuntimeWarning,
            stacklevel=2,
        )
    history = _history(scene, sim.columns())
    diag = sim.diagnostics()
    heat_state = sim.heat_state()
    diagnostics = {
        "steps": sim.step,
        "dt": scene.dt,
        "wall_time": wall,
        "rebuilds": diag["rebuilds"],
        "partial": partial,
        "resumed_from_step": resumed_from,
        "checkpoint": None if path is None else str(path),
        "notes": list(scene.notes),
        "energy": None if heat_state is None else _energy(heat_state, plan),
        "particles": pl.DataFrame(
            {
                "particle": np.arange(len(scene.particles), dtype=np.int64),
                "neighbours": diag["neighbours"],
                "condition_number": diag["condition_number"],
                "order_used": diag["order_used"],
            }
        ).with_columns(pl.col("condition_number").fill_nan(None)),
    }
    return Result(scene, history, summarise(history), diagnostics, partial)


def _checkpoint_interval(every: object) -> tuple[int | None, float | None]:
    """(steps, seconds) from ``checkpoint_every``; one of them is None."""
    if every is None:
        return None, None
    if isinstance(every, bool) or not isinstance(every, int | float):
        raise InputError(
            f"checkpoint_every: expected an int (steps) or a float (seconds), got {every!r}",
            "checkpoint_every",
        )
    if isinstance(every, int):
        if every < 1:
            raise InputError(f"checkpoint_every: {every} steps; it must be at least 1", "checkpoint_every")
        return every, None
    if not (math.isfinite(every) and every > 0):
        raise InputError(
            f"checkpoint_every: {every!r} s; it must be a positive finite number of seconds",
            "checkpoint_every",
        )
    return None, float(every)


# what a changed input is called in an error (plan key -> scene field)
_FIELD_NAMES = {
    "r": "particles.r", "z": "particles.z", "diameter": "particles.diameter", "h": "particles.h",
    "material": "particles.material", "group": "particles.size_code",
    "rho_particle": "materials.rho_particle", "rho_melt": "materials.rho_melt",
    "solidus": "materials.solidus", "law_form": "materials.viscosity", "law_eta": "materials.viscosity",
    "law_t_ref": "materials.viscosity", "law_activation": "materials.viscosity",
    "omega": "spin", "r_stop": "pellet.r_outer", "steps": "t_end", "output_every": "output_interval",
    "history_time": "temperature.time", "history_temperature": "temperature.temperature",
    "heat_every": "temperature.heat_dt", "heat_initial_energy": "temperature.problem",
}  # fmt: skip


def _feed(h: Any, v: object) -> None:
    """Hash a value canonically: floats by their bits, arrays by dtype, shape and bytes."""
    if isinstance(v, np.ndarray):
        h.update(f"nd:{v.dtype.str}:{v.shape}:".encode())
        h.update(np.ascontiguousarray(v).tobytes())
    elif dataclasses.is_dataclass(v) and not isinstance(v, type):
        h.update(f"dc:{type(v).__qualname__}:".encode())
        for f in dataclasses.fields(v):
            if f.compare:
                h.update(f.name.encode())
                _feed(h, getattr(v, f.name))
    elif isinstance(v, list | tuple):
        h.update(f"seq:{len(v)}:".encode())
        for x in v:
            _feed(h, x)
    elif isinstance(v, dict):
        h.update(f"map:{len(v)}:".encode())
        for k in sorted(v, key=str):
            _feed(h, str(k))
            _feed(h, v[k])
    elif isinstance(v, float):
        h.update(b"f:" + struct.pack("<d", v))
    else:
        h.update(f"{type(v).__name__}:{v!r};".encode())


def _digest(v: object) -> str:
    h = hashlib.sha256()
    _feed(h, v)
    return h.hexdigest()[:20]


def _fingerprint(scene: Scene, plan: dict[str, Any]) -> dict[str, str]:
    """A hash per input of the run, keyed by the scene field it comes from."""
    out: dict[str, str] = {}
    for key, value in plan.items():
        if key == "heat":
            continue
        name = _FIELD_NAMES.get(key, key)
        out[name] = _digest([out.get(name, ""), value])
    out["particles.names"] = _digest([(p.material, p.size_code) for p in scene.particles])
    out["pellet.r_inner"] = _digest(float(scene.pellet.r_inner))
    if isinstance(scene.temperature, SolvedTemperature):
        out["temperature.problem"] = _digest([out.get("temperature.problem", ""), scene.temperature.problem])
    return out


_SCALARS = ("step", "hint", "rebuilds", "temp_dirty")
_HEAT_SCALARS = ("time", "steps", "released", "lost")


def _write_checkpoint(path: Path, sim: _core.Simulation, fingerprint: dict[str, str]) -> None:
    """The simulation's state to ``path``, atomically (a temporary file, then os.replace)."""
    from shsph import __version__

    state = sim.get_state()
    arrays: dict[str, Any] = {}
    meta: dict[str, Any] = {
        "format": CHECKPOINT_FORMAT,
        "version": __version__,
        "fields": fingerprint,
        "step": int(state["step"]),
        "steps": sim.steps,
    }
    for key, value in state.items():
        if key in _SCALARS:
            arrays[key] = np.asarray(value)
        elif key == "columns":
            for k, v in value.items():
                arrays[f"columns.{k}"] = v
        elif key == "heat":
            if value is not None:
                for k, v in value.items():
                    arrays[f"heat.{k}"] = np.asarray(v)
        else:
            arrays[key] = value
    meta["heat"] = state["heat"] is not None
    arrays["meta"] = np.array(json.dumps(meta, sort_keys=True))
    path.parent.mkdir(parents=True, exist_ok=True)
    # a fresh name beside the target (same file system: os.replace is atomic), mode 0o666 & ~umask
    tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    with _interrupt_held():
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, allow_pickle=False, **arrays)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


@contextlib.contextmanager
def _interrupt_held() -> Iterator[None]:
    """Ctrl-C during the block is held until the block ends, then raised as
    KeyboardInterrupt: a checkpoint is written whole or not at all. (Python
    raises KeyboardInterrupt between bytecodes, so one arriving just after
    ``os.open`` returned, before the ``try``, left the temporary file behind.)
    Only where Python's own handler is installed, in the main thread (the one
    that receives KeyboardInterrupt); a write that fails raises its own error."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is not signal.default_int_handler
    ):
        yield
        return
    held: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if held:
        raise KeyboardInterrupt


def _read_checkpoint(path: Path, fingerprint: dict[str, str]) -> dict[str, Any]:
    """A checkpoint as the state dict ``Simulation.set_state`` takes, after checking it
    belongs to this scene and this version of shsph."""
    from shsph import __version__

    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        meta = json.loads(str(arrays.pop("meta")))
        if not isinstance(meta, dict):
            raise ValueError("the metadata is not a JSON object")
        fields = meta["fields"]
        version, fmt, has_heat = meta["version"], meta["format"], bool(meta["heat"])
    except (OSError, ValueError, KeyError, TypeError, EOFError) as exc:
        raise InputError(
            f"checkpoint: cannot read {str(path)!r} as a shsph checkpoint ({exc})", "checkpoint"
        ) from exc
    if fmt != CHECKPOINT_FORMAT or version != __version__:
        raise InputError(
            f"checkpoint: {str(path)!r} was written by shsph {version} (format {fmt}); this is shsph "
            f"{__version__} (format {CHECKPOINT_FORMAT}), which cannot continue it bit for bit",
            "checkpoint",
        )
    if not isinstance(fields, dict):
        raise InputError(f"checkpoint: {str(path)!r} has no scene fingerprint", "checkpoint")
    for name in sorted(set(fields) | set(fingerprint)):
        if fields.get(name) != fingerprint.get(name):
            raise InputError(
                f"{name}: differs from the scene checkpoint {str(path)!r} was written for; "
                "resume=False starts the run again",
                name,
            )
    columns: dict[str, Any] = {}
    heat: dict[str, Any] = {}
    state: dict[str, Any] = {"columns": columns, "heat": heat if has_heat else None}
    for key, value in arrays.items():
        if key in _SCALARS:
            state[key] = value.item()
        elif key.startswith("columns."):
            columns[key.removeprefix("columns.")] = value
        elif key.startswith("heat."):
            sub = key.removeprefix("heat.")
            heat[sub] = value.item() if sub in _HEAT_SCALARS else value
        else:
            state[key] = value
    return state


def _energy(state: dict[str, Any], plan: dict[str, Any]) -> dict[str, float]:
    """Energy balance of the solved heat problem (J per radian of the axisymmetric section)."""
    initial = float(plan["heat_initial_energy"])
    final = float(state["energy"])
    released, lost = float(state["released"]), float(state["lost"])
    residual = final - (initial + released - lost)
    return {
        "initial": initial,
        "final": final,
        "released": released,
        "lost": lost,
        "residual": residual,
        "relative_residual": residual / max(abs(initial), 1e-300),
        "heat_steps": int(state["steps"]),
    }


def _history(scene: Scene, cols: dict[str, Any]) -> pl.DataFrame:
    parts = scene.particles
    idx = cols["particle"].astype(np.int64)
    # per-particle columns gathered by index (strings stay in Polars: fast)
    per = pl.DataFrame(
        {
            "material": [p.material for p in parts],
            "size_code": [p.size_code for p in parts],
            "diameter": np.array([p.diameter for p in parts], dtype=np.float64),
            "z": np.array([p.z for p in parts], dtype=np.float64),
        }
    )[idx]
    r0 = np.array([p.r for p in parts], dtype=np.float64)[idx]
    frame = pl.DataFrame(
        {
            "time": cols["time"],
            "particle": idx,
            "material": per["material"],
            "size_code": per["size_code"],
            "diameter": per["diameter"],
            "r": cols["r"],
            "z": per["z"],
            "temperature": cols["temperature"],
            "viscosity": cols["viscosity"],
            "velocity": cols["velocity"],
            "velocity_exact": cols["velocity_exact"],
            "velocity_gradient": cols["velocity_gradient"],
            "displacement": cols["r"] - r0,
            "depth": np.maximum(0.0, cols["r"] - scene.pellet.r_inner),
            "arrested": cols["arrested"],
            "at_boundary": cols["at_boundary"],
        }
    )
    # solids have no viscosity: null, not NaN
    return frame.with_columns(pl.col("viscosity").fill_nan(None))


def summarise(history: pl.DataFrame) -> pl.DataFrame:
    """One row per (material, size_code) of moving particles."""
    moving = history.filter(pl.col("viscosity").is_not_null().any().over("particle"))
    last = moving.filter(pl.col("time") == pl.col("time").max())
    depth = last.group_by("material", "size_code").agg(
        infiltration_depth=pl.col("depth").mean(),
        infiltration_depth_max=pl.col("depth").max(),
        particles=pl.col("particle").n_unique(),
    )
    events = moving.group_by("material", "size_code").agg(
        arrest_time=pl.col("time").filter(pl.col("arrested")).min(),
        boundary_time=pl.col("time").filter(pl.col("at_boundary")).min(),
        peak_velocity=pl.col("velocity").max(),
    )
    return (
        depth.join(events, on=["material", "size_code"])
        .select(
            "material",
            "size_code",
            "infiltration_depth",
            "infiltration_depth_max",
            "arrest_time",
            "boundary_time",
            "peak_velocity",
            "particles",
        )
        .sort("material", "size_code")
    )
