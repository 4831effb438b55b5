"""Scenes: a validated description of a centrifugal settling run (SI units).

A :class:`Scene` holds the particles, the materials, the spin, the pellet
geometry, the temperature history and the time stepping. ``Scene.validate``
raises :class:`shsph.InputError` naming the bad field (``particles[3].diameter``,
``spin.g_level``, ``dt`` ...); :func:`shsph.run` calls it before anything runs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl

from shsph.errors import InputError
from shsph.heat import SolvedTemperature
from shsph.materials import Material

__all__ = ["Particle", "Pellet", "PrescribedTemperature", "Scene", "Spin"]

STANDARD_GRAVITY = 9.80665
INTEGRATORS = ("forward_euler", "exponential")
KERNELS = ("revised_gaussian", "cubic_spline", "wendland_c2")


def _positive(where: str, v: Any) -> None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and v > 0):
        raise InputError(f"{where}: value is {v!r}; it must be a positive finite number", where)


@dataclass(frozen=True)
class Particle:
    """One particle: material name, size code, diameter d (m), smoothing
    length h (m), and position (r, z) in m (r from the pipe axis)."""

    material: str
    size_code: str
    diameter: float
    h: float
    r: float
    z: float


@dataclass(frozen=True)
class Spin:
    """The pipe's spin: ``g_level`` times standard gravity at ``radius`` (m), or ``rpm``."""

    g_level: float | None = None
    radius: float | None = None
    rpm: float | None = None

    def check(self) -> None:
        if self.rpm is not None:
            if self.g_level is not None:
                raise InputError("spin: give g_level (with radius) or rpm, not both", "spin")
            _positive("spin.rpm", self.rpm)
            return
        if self.g_level is None:
            raise InputError("spin: give g_level (with radius) or rpm", "spin")
        _positive("spin.g_level", self.g_level)
        _positive("spin.radius", self.radius)

    @property
    def omega(self) -> float:
        """Angular speed, rad/s."""
        if self.rpm is not None:
            return 2 * math.pi * self.rpm / 60.0
        assert self.g_level is not None
        assert self.radius is not None
        return math.sqrt(self.g_level * STANDARD_GRAVITY / self.radius)

    @property
    def revolutions_per_second(self) -> float:
        """n = omega / (2 pi), the paper's rotation speed per second."""
        return self.omega / (2 * math.pi)


@dataclass(frozen=True)
class Pellet:
    """The porous TiC pellet, a ring against the pipe wall: its inner surface
    at ``r_inner`` (m, where infiltration depth is 0) and its bottom at
    ``r_outer`` (m, the pipe's inner wall), where moving particles stop."""

    r_inner: float
    r_outer: float

    def check(self) -> None:
        _positive("pellet.r_inner", self.r_inner)
        _positive("pellet.r_outer", self.r_outer)
        if self.r_outer <= self.r_inner:
            raise InputError(
                f"pellet.r_outer: {self.r_outer} must exceed r_inner = {self.r_inner}",
                "pellet.r_outer",
            )


@dataclass(frozen=True)
class PrescribedTemperature:
    """A uniform temperature history T(t) (s, K), linearly interpolated.

    No heat equation is built for a scene with a prescribed history.
    """

    time: npt.NDArray[np.float64]
    temperature: npt.NDArray[np.float64]
    note: str = ""

    @classmethod
    def from_frame(cls, frame: pl.DataFrame, note: str = "") -> PrescribedTemperature:
        """From a Polars frame with columns ``time`` (s) and ``temperature`` (K)."""
        for col in ("time", "temperature"):
            if col not in frame.columns:
                raise InputError(
                    f"temperature: the frame has no column {col!r} (columns: {frame.columns})",
                    "temperature",
                )
        try:
            t = frame["time"].cast(pl.Float64).to_numpy()
            v = frame["temperature"].cast(pl.Float64).to_numpy()
        except pl.exceptions.PolarsError as exc:
            raise InputError(f"temperature: columns must be numeric ({exc})", "temperature") from exc
        return cls(np.ascontiguousarray(t), np.ascontiguousarray(v), note)

    @classmethod
    def from_csv(cls, path: str | Path) -> PrescribedTemperature:
        """From a CSV file with a header ``time,temperature``."""
        try:
            frame = pl.read_csv(path)
        except (OSError, pl.exceptions.PolarsError) as exc:
            raise InputError(
                f"temperature.csv: cannot read {str(path)!r} ({exc})", "temperature.csv"
            ) from exc
        return cls.from_frame(frame, note=f"from {path}")

    def frame(self) -> pl.DataFrame:
        """The history as a frame (time, temperature)."""
        return pl.DataFrame({"time": self.time, "temperature": self.temperature})

    def check(self, t_end: float) -> None:
        t, v = self.time, self.temperature
        if t.ndim != 1 or v.ndim != 1 or t.shape != v.shape or t.size == 0:
            raise InputError(
                "temperature: time and temperature must be equal-length 1-D arrays, "
                f"got {t.shape} and {v.shape}",
                "temperature",
            )
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            raise InputError(
                f"temperature.time[{bad[0]}]: value is {t[bad[0]]}", f"temperature.time[{bad[0]}]"
            )
        bad = np.flatnonzero(~(np.isfinite(v) & (v > 0)))
        if bad.size:
            i = int(bad[0])
            raise InputError(
                f"temperature.temperature[{i}]: value is {v[i]}; temperatures are absolute (K) and positive",
                f"temperature.temperature[{i}]",
            )
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise InputError(f"temperature.time[{i}]: times must increase strictly", f"temperature.time[{i}]")
        if t[0] > 0 or t[-1] < t_end:
            raise InputError(
                f"temperature.time: the history covers [{t[0]}, {t[-1]}] s but the run needs [0, {t_end}] s",
                "temperature.time",
            )


@dataclass(frozen=True)
class Scene:
    """A centrifugal settling run. See :func:`shsph.cases.centrifugal_thermite`."""

    particles: tuple[Particle, ...]
    materials: Mapping[str, Material]
    spin: Spin
    pellet: Pellet
    temperature: PrescribedTemperature | SolvedTemperature
    dt: float = 1e-6
    t_end: float = 3.0
    output_interval: float = 1e-3
    integrator: str = "forward_euler"
    gravity: float = STANDARD_GRAVITY
    kernel: str = "revised_gaussian"
    name: str = "scene"
    notes: Sequence[str] = field(default=(), compare=False)

    def replace(self, **changes: Any) -> Scene:
        """A copy with some fields changed."""
        return replace(self, **changes)

    @property
    def steps(self) -> int:
        """Number of time steps, round(t_end / dt)."""
        return round(self.t_end / self.dt)

    @property
    def output_every(self) -> int:
        """Steps between recorded outputs."""
        return max(1, round(self.output_interval / self.dt))

    def validate(self) -> None:
        """Raise :class:`shsph.InputError` naming the first bad field."""
        if len(self.particles) == 0:
            raise InputError("particles: the particle set is empty", "particles")
        for name, mat in self.materials.items():
            if not isinstance(mat, Material):
                raise InputError(f"materials.{name}: not a shsph.Material", f"materials.{name}")
            mat.check(f"materials.{name}")
        for i, p in enumerate(self.particles):
            where = f"particles[{i}]"
            if p.material not in self.materials:
                raise InputError(
                    f"{where}.material: unknown material {p.material!r}; "
                    f"the scene has {sorted(self.materials)}",
                    f"{where}.material",
                )
            _positive(f"{where}.diameter", p.diameter)
            _positive(f"{where}.h", p.h)
            if not (isinstance(p.r, int | float) and math.isfinite(p.r) and p.r >= 0):
                raise InputError(f"{where}.r: value is {p.r!r}; radii must be >= 0", f"{where}.r")
            if not (isinstance(p.z, int | float) and math.isfinite(p.z)):
                raise InputError(f"{where}.z: value is {p.z!r}", f"{where}.z")
        self.spin.check()
        self.pellet.check()
        _positive("dt", self.dt)
        _positive("t_end", self.t_end)
        _positive("output_interval", self.output_interval)
        for name, span in (("t_end", self.t_end), ("output_interval", self.output_interval)):
            ratio = span / self.dt
            if not ratio < 1e15:
                raise InputError(
                    f"dt: {self.dt!r} s makes {name} = {span!r} s {ratio:.3e} steps (more than 1e15)", "dt"
                )
        if self.steps < 1:
            raise InputError(f"t_end: {self.t_end} s is shorter than one step dt = {self.dt} s", "t_end")
        if abs(self.steps * self.dt - self.t_end) > 1e-9 * self.t_end:
            raise InputError(
                f"t_end: {self.t_end} s is not a whole number of steps dt = {self.dt} s", "t_end"
            )
        rows = (self.steps // self.output_every + 2) * len(self.particles)
        if rows > 200_000_000:
            raise InputError(
                f"output_interval: {self.output_interval} s would record {rows:.3e} history rows "
                "(more than 2e8); record less often",
                "output_interval",
            )
        if self.integrator not in INTEGRATORS:
            raise InputError(
                f"integrator: unknown {self.integrator!r}; expected one of {INTEGRATORS}",
                "integrator",
            )
        if self.kernel not in KERNELS:
            raise InputError(f"kernel: unknown {self.kernel!r}; expected one of {KERNELS}", "kernel")
        if not (isinstance(self.gravity, int | float) and math.isfinite(self.gravity)):
            raise InputError(f"gravity: value is {self.gravity!r}", "gravity")
        self.temperature.check(self.t_end)
