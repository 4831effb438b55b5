"""The heat balance (6) on particles: reaction kinetics, solved temperatures.

Physical sign (the paper prints the conduction term with a minus sign, which
taken literally is anti-diffusion and blows up)::

    rho c_p dT/dt = k lap(T) + q,   q = rho Q_r da/dt,   da/dt = k0 (1 - a)^n exp(-E / (R T))

The conduction operator is ``laplacian="default"`` (M-matrix stencils with
harmonic-mean pair conductivities: no growing mode for any h/dx, cloud,
boundary or the axis; exact for quadratics where the neighbourhood allows),
``"brookshaw"`` (the Cleary-Monaghan form: an M-matrix, exactly conservative,
second order on regular lattices only), ``"quartic"`` (fourth order: weighted
least-squares stencils exact for every polynomial of degree <= 4, the default's
row where a particle's fit is refused, e.g. at free edges; needs h >= 1.6 dx;
fourth order only where the conductivity is uniform; not an M-matrix, so its
stability is proved by an energy estimate on banded clouds or checked by the
spectrum estimate; implicit steps factor ``I - c A`` directly while its rows
stay diagonally dominant, about ``alpha dt <= 1.9 dx^2`` for Crank-Nicolson
(``0.95 dx^2`` backward Euler) at h = 1.6 dx, and beyond that where the energy
estimate holds (then elimination without pivoting meets no zero pivot; the
factor must also solve a test system to 1e-10), else BiCGStab; with fourth
order in space, ``dt ~ dx^2`` balances Crank-Nicolson's second order in time) or ``"msph"``
(the paper's direct form: k times the MSPH Laplacian of :class:`shsph.Operators`,
exact for quadratics but prone to growing modes; see ``shsph.Operators``).
In a scene the geometry is axisymmetric: ``(1/r) d/dr (r k dT/dr) + d/dz (k dT/dz)``.
Boundary conditions per particle: fixed
(Dirichlet, holds its initial value), insulated (the default: a free surface),
or convective/radiative loss through ``area_per_volume`` (1/m).
Explicit (``forward_euler``, ``ssp_rk3``) or implicit (``backward_euler``,
``crank_nicolson``) steps; before marching the operator's spectrum is
estimated and an operator with a growing mode is refused
(:class:`shsph.UnstableOperatorError`). SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from shsph import _core
from shsph.errors import InputError

__all__ = ["HeatProblem", "Reaction", "SolvedTemperature", "lattice"]

# molar masses, kg/mol
FE2O3_2AL = 0.15969 + 2 * 0.026982
TIC_MOLAR = 0.04787 + 0.012011


@dataclass(frozen=True)
class Reaction:
    """Arrhenius kinetics: heat (J/kg of reactant), k0 (1/s), activation
    energy (J/mol), order n."""

    heat: float
    k0: float
    activation_energy: float
    order: float = 1.0

    @classmethod
    def thermite(cls, k0: float = 1e9) -> Reaction:
        """Fe2O3 + 2Al -> Al2O3 + 2Fe: Table 3's 836 kJ/mol (3.91 MJ/kg of
        mixture) and E = 145 kJ/mol. k0 is not in the paper: illustrative."""
        return cls(836e3 / FE2O3_2AL, k0, 145e3, 1.0)

    @classmethod
    def titanium_carbide(cls, k0: float = 1e17) -> Reaction:
        """Ti + C -> TiC: Table 3's 183 kJ/mol (3.06 MJ/kg) and E = 560 kJ/mol.
        k0 is not in the paper: illustrative."""
        return cls(183e3 / TIC_MOLAR, k0, 560e3, 1.0)

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.heat, self.k0, self.activation_energy, self.order)


def lattice(x0: float, x1: float, y0: float, y1: float, spacing: float) -> npt.NDArray[np.float64]:
    """Points of a regular 2D lattice covering [x0, x1] x [y0, y1], (N, 2)."""
    nx = round((x1 - x0) / spacing) + 1
    ny = round((y1 - y0) / spacing) + 1
    x, y = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny))
    return np.column_stack([x.ravel(), y.ravel()])


def _arr(name: str, value: Any, n: int) -> npt.NDArray[np.float64]:
    a = np.atleast_1d(np.asarray(value, dtype=np.float64))
    if a.ndim != 1 or a.shape[0] not in (1, n):
        raise InputError(f"{name}: expected a number or {n} values, got shape {a.shape}", name)
    return np.ascontiguousarray(a)


@dataclass(frozen=True)
class HeatProblem:
    """A heat problem on a particle cloud (1D points (N,), or 2D (N, 2)).

    Per-particle properties may be numbers or (N,) arrays: rho (kg/m^3),
    heat_capacity (J/(kg K)), conductivity (W/(m K)), initial (K),
    conversion (initial a in [0, 1]). ``fixed``: boolean mask of Dirichlet
    particles; ``area_per_volume`` (1/m, exposed area per particle volume) with
    ``h_conv`` (W/(m^2 K)) and ``emissivity`` (numbers or (N,) arrays) losing
    heat to ``ambient`` (K).
    """

    points: npt.NDArray[np.float64]
    h: Any
    rho: Any
    heat_capacity: Any
    conductivity: Any
    initial: Any
    conversion: Any = 1.0
    reaction: Reaction | None = None
    fixed: npt.NDArray[np.bool_] | None = None
    area_per_volume: Any = None
    h_conv: Any = 0.0
    emissivity: Any = 0.0
    ambient: float = 300.0
    geometry: str = "planar"
    kernel: str = "revised_gaussian"
    laplacian: str = "default"
    note: str = field(default="", compare=False)

    @property
    def dim(self) -> int:
        p = np.asarray(self.points)
        return 1 if p.ndim == 1 else int(p.shape[1])

    def solve(
        self,
        t_end: float,
        dt: float | str = "auto",
        integrator: str = "forward_euler",
        subcycle: bool = False,
        *,
        max_steps: int = 10_000_000,
    ) -> tuple[npt.NDArray[np.float64], int, float]:
        """March to ``t_end`` (s). ``dt="auto"``: 0.9 of the stable explicit
        step (explicit integrators only). Returns (temperature, steps, dt used).

        A run that would take more than ``max_steps`` steps (substeps of
        ``subcycle=True`` included) is refused with an :class:`InputError` on
        ``dt`` before it starts: a stiff problem marched explicitly (use an
        implicit integrator with a larger ``dt``). The march runs in chunks of
        about 2e7 particle-updates, so Ctrl-C stops it within a second
        (KeyboardInterrupt; the result is discarded)."""
        if (
            isinstance(t_end, bool)
            or not isinstance(t_end, int | float)
            or not (math.isfinite(t_end) and t_end > 0)
        ):
            raise InputError(f"t_end: expected a positive finite number of seconds, got {t_end!r}", "t_end")
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise InputError(f"max_steps: expected a positive integer, got {max_steps!r}", "max_steps")
        solver = self.solver()
        if dt == "auto":
            stable = float(solver.stability()["stable_dt_explicit"])
            if not stable > 0:
                raise InputError(f"dt: 'auto' needs a positive stable explicit step, got {stable}", "dt")
            count = math.ceil(t_end / (0.9 * stable)) if t_end / (0.9 * stable) < 2**62 else 2**62
        elif isinstance(dt, int | float) and not isinstance(dt, bool) and math.isfinite(dt) and dt > 0:
            count = round(t_end / dt) if t_end / dt < 2**62 else 2**62
        else:
            raise InputError(f"dt: expected a positive number or 'auto', got {dt!r}", "dt")
        steps = max(1, count)
        step = t_end / steps
        total = steps if steps > max_steps else steps * solver.substeps(step, integrator, subcycle)
        if total > max_steps:
            raise InputError(
                f"dt: reaching t_end = {t_end:g} s takes {total} steps of {t_end / total:.3e} s, more than "
                f"max_steps = {max_steps}; use an implicit integrator ('backward_euler', "
                "'crank_nicolson') with a larger dt, or raise max_steps",
                "dt",
            )
        # chunks of ~2e7 particle-updates: Python sees Ctrl-C between them
        chunk = max(1, (20_000_000 * steps) // (total * len(np.atleast_1d(np.asarray(self.points)))))
        done = 0
        while done < steps:
            k = min(chunk, steps - done)
            solver.advance(k, step, integrator, subcycle)
            done += k
        return solver.temperature(), steps, step

    def solver(self) -> _core.HeatSolver:
        """Validate and compile (raises InputError / IllConditionedError)."""
        p = np.asarray(self.points, dtype=np.float64)
        if p.ndim not in (1, 2) or p.shape[0] == 0:
            raise InputError(f"points: expected (N,) or (N, D), got shape {p.shape}", "points")
        n = p.shape[0]
        fixed: npt.NDArray[np.bool_] | list[bool] | None = None
        if self.fixed is not None:
            mask = np.asarray(self.fixed).ravel()  # (contiguous: ravel copies a strided one)
            # a bool array goes as it is (1e7 flags one by one took ~0.3 s)
            fixed = mask if mask.dtype == np.bool_ else [bool(x) for x in mask]
        area = None if self.area_per_volume is None else _arr("area_per_volume", self.area_per_volume, n)
        return _core.HeatSolver(
            np.ascontiguousarray(p).ravel(),
            self.dim,
            _arr("h", self.h, n),
            _arr("rho", self.rho, n),
            _arr("heat_capacity", self.heat_capacity, n),
            _arr("conductivity", self.conductivity, n),
            _arr("initial", self.initial, n),
            _arr("conversion", self.conversion, n),
            geometry=self.geometry,
            kernel=self.kernel,
            laplacian=self.laplacian,
            reaction=None if self.reaction is None else self.reaction.as_tuple(),
            fixed=fixed,
            area_per_volume=area,
            h_conv=_arr("h_conv", self.h_conv, n),
            emissivity=_arr("emissivity", self.emissivity, n),
            ambient=float(self.ambient),
        )


@dataclass(frozen=True)
class SolvedTemperature:
    """Solve the heat balance on a 2D thermal cloud (r, z) in a scene.

    ``problem`` is a 2D axisymmetric :class:`HeatProblem`; each moving
    particle takes the Shepard interpolation of the cloud's temperature
    within 2 h of it. ``heat_dt`` (s) is the heat solver's step, a multiple
    of the scene's dt (``None``: the largest multiple within half
    Gershgorin's bound).
    """

    problem: HeatProblem
    heat_dt: float | None = None
    note: str = ""

    def check(self, t_end: float) -> None:
        if self.problem.dim != 2:
            raise InputError("temperature.problem: a scene's thermal cloud must be 2D (r, z)", "temperature")
        if self.heat_dt is not None and not (math.isfinite(self.heat_dt) and self.heat_dt > 0):
            raise InputError(f"temperature.heat_dt: value is {self.heat_dt}", "temperature.heat_dt")
