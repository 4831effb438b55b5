"""Built-in scenes: the seed paper's centrifugal thermite case."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from shsph.errors import InputError
from shsph.heat import HeatProblem, SolvedTemperature, lattice
from shsph.materials import ALUMINA_SOLIDUS, IRON_MELTING, TIC, paper_materials
from shsph.scene import Particle, Pellet, PrescribedTemperature, Scene, Spin

__all__ = ["SIZE_CODES", "centrifugal_thermite", "paper_temperature_history"]

SIZE_CODES: dict[str, tuple[float, float]] = {
    # Table 2: (diameter d, smoothing length h), metres
    "dp1": (100e-6, 2.5e-3),
    "dp2": (120e-6, 3.5e-3),
    "dp3": (70e-6, 1.5e-3),
}

PIPE_INNER_RADIUS = 0.0345  # m (inner diameter 69 mm)
PEAK_TEMPERATURE = 2830.0 + 273.15  # K, the pyrometer's maximum


def paper_temperature_history(
    t_end: float = 3.0,
    peak: float = PEAK_TEMPERATURE,
    start: float = 2500.0,
    t_peak: float = 0.05,
    alumina_solidifies: float = 0.7,
    iron_solidifies: float = 2.5,
    samples: int = 3001,
) -> PrescribedTemperature:
    """A uniform history CONSTRUCTED from the paper's text, not measured.

    A linear rise from ``start`` (K, the melt just after ignition) to ``peak``
    (2830 C) at ``t_peak``, then Newtonian cooling
    ``T = T_a + (peak - T_a) exp(-(t - t_peak) / tau)`` with ``T_a`` and
    ``tau`` chosen so that T crosses the alumina solidus (2050 C) at
    ``alumina_solidifies`` s and the iron solidus (1535 C) at
    ``iron_solidifies`` s, as the paper reports.
    """
    if isinstance(peak, bool) or not isinstance(peak, int | float) or not (ALUMINA_SOLIDUS < peak < 1e5):
        raise InputError(
            f"peak_temperature: value is {peak!r} K; the constructed history needs a peak "
            f"above the alumina solidus ({ALUMINA_SOLIDUS} K) and below 1e5 K",
            "peak_temperature",
        )
    t1, t2 = alumina_solidifies - t_peak, iron_solidifies - t_peak
    s1, s2 = ALUMINA_SOLIDUS, IRON_MELTING

    def mismatch(ta: float) -> float:
        tau = t1 / math.log((peak - ta) / (s1 - ta))
        return ta + (peak - ta) * math.exp(-t2 / tau) - s2

    lo, hi = 0.0, s2 - 1e-6  # bisection on the ambient temperature
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mismatch(lo) * mismatch(mid) <= 0:
            hi = mid
        else:
            lo = mid
    ta = 0.5 * (lo + hi)
    tau = t1 / math.log((peak - ta) / (s1 - ta))
    t = np.linspace(0.0, max(t_end, iron_solidifies + 0.5), samples)
    temp = np.where(
        t < t_peak,
        start + (peak - start) * t / t_peak,
        ta + (peak - ta) * np.exp(-(t - t_peak) / tau),
    )
    note = (
        f"constructed from the paper's text (not measured): {start:.0f} K -> {peak:.2f} K at "
        f"{t_peak} s, then T_a + (T_p - T_a) exp(-(t - {t_peak}) / tau), T_a = {ta:.1f} K, "
        f"tau = {tau:.3f} s (alumina solidus at {alumina_solidifies} s, iron at {iron_solidifies} s)"
    )
    return PrescribedTemperature(t, temp, note)


def solved_thermal_domain(
    surface: float,
    spacing: float = 0.5e-3,
    initial: float = PEAK_TEMPERATURE,
    z_length: float = 0.036,
) -> SolvedTemperature:
    """An ILLUSTRATIVE solved temperature for the paper scene (axisymmetric).

    A lattice of thermal particles (``spacing``, h = 1.2 spacing) over
    r in [surface - 3 mm, 34.5 mm] and z in [0, ``z_length``]: thermite melt
    inside the pellet surface (alumina's density and heat capacity), the TiC
    pellet outside (Table 3; k = 47 W/m K everywhere). Everything starts at
    ``initial`` (K), just after the reactions (conversion 1). Losses: radiation
    (emissivity 0.8) and convection (50 W/m^2 K) to 300 K through the free inner
    face, and contact cooling into the steel pipe (5000 W/m^2 K) at the outer
    row. Heat leaves only through these faces (z ends insulated). Conduction:
    the Brookshaw form (an M-matrix and exactly conservative on this lattice,
    so the energy balance closes to round-off).
    """
    pts = lattice(surface - 3e-3, PIPE_INNER_RADIUS, 0.0, z_length, spacing)
    r = pts[:, 0]
    melt = r < surface - 1e-12
    rho = np.where(melt, 3950.0, TIC.rho_particle)
    cp = np.where(melt, 880.0, TIC.heat_capacity)
    inner = np.isclose(r, r.min())
    outer = np.isclose(r, r.max())
    # A/V of a boundary row = 1 / spacing
    area = np.where(inner | outer, 1.0 / spacing, 0.0)
    problem = HeatProblem(
        points=pts,
        h=1.2 * spacing,
        rho=rho,
        heat_capacity=cp,
        conductivity=47.0,
        initial=initial,
        conversion=1.0,
        area_per_volume=area,
        h_conv=np.where(outer, 5000.0, 50.0),
        emissivity=np.where(outer, 0.0, 0.8),
        ambient=300.0,
        geometry="axisymmetric",
        # conservative on this regular lattice (energy balance to round-off), an M-matrix
        laplacian="brookshaw",
        note="illustrative solved temperature (see shsph.cases.solved_thermal_domain)",
    )
    return SolvedTemperature(problem, note=problem.note)


def centrifugal_thermite(**overrides: Any) -> Scene:
    """The seed paper's scene: 29 particles (5 TiC pellet, 24 molten) in (r, z).

    For each material (iron, alumina) and each size code (Table 2: dp1
    d = 100 um, h = 2.5 mm; dp2 120 um, 3.5 mm; dp3 70 um, 1.5 mm) a 2 x 2
    block of molten particles sits at the pellet's inner surface
    (r = 24.0 and 24.5 mm); the five TiC particles represent the pellet at
    r = 29.5 mm. The pellet is a 10 mm ring from r = 24.5 mm (infiltration
    depth 0) to the pipe's inner wall at 34.5 mm, where particles stop.
    Spin: 280 g at the pipe's inner radius (34.5 mm), n ~ 45 rev/s. Forward
    Euler at dt = 1 us for 3 s, outputs every 1 ms. The temperature history
    is :func:`paper_temperature_history` (constructed, not measured).
    Viscosities: ``viscosity="literature"`` (Brooks et al. for iron, an
    illustrative law for alumina; see :mod:`shsph.materials`), or
    ``"paper"`` / ``"paper_literal"`` for equation (8) with the paper's values.

    Overrides (keywords): ``sizes`` (subset of dp1/dp2/dp3), ``viscosity``,
    ``g_level``, ``spin_radius``, ``rpm``, ``dt``, ``t_end``,
    ``output_interval``, ``integrator``, ``temperature``
    (a :class:`PrescribedTemperature`, a :class:`shsph.heat.SolvedTemperature`, or
    ``"solved"`` for :func:`solved_thermal_domain`), ``peak_temperature`` (K),
    ``pellet_thickness`` (m), ``kernel``, ``gravity``.
    """
    allowed = {
        "sizes", "viscosity", "g_level", "spin_radius", "rpm", "dt", "t_end", "output_interval",
        "integrator", "temperature", "peak_temperature", "pellet_thickness", "kernel", "gravity",
    }  # fmt: skip
    unknown = sorted(set(overrides) - allowed)
    if unknown:
        raise InputError(
            f"{unknown[0]}: unknown override of centrifugal_thermite; expected one of {sorted(allowed)}",
            unknown[0],
        )
    sizes = tuple(overrides.get("sizes", ("dp1", "dp2", "dp3")))
    for s in sizes:
        if s not in SIZE_CODES:
            raise InputError(f"sizes: unknown size code {s!r}; expected dp1, dp2 or dp3", "sizes")
    t_end = overrides.get("t_end", 3.0)
    thickness = overrides.get("pellet_thickness", 0.010)
    if not (isinstance(thickness, int | float) and 0 < thickness < PIPE_INNER_RADIUS):
        raise InputError(f"pellet_thickness: value is {thickness!r} m", "pellet_thickness")
    surface = PIPE_INNER_RADIUS - thickness
    particles: list[Particle] = []
    for k in range(5):
        z = 0.004 + 0.006 * k
        particles.append(Particle("TiC", "pellet", 1e-3, 2.5e-3, surface + 0.5 * thickness, z))
    block = 0
    for material in ("iron", "alumina"):
        for code in sizes:
            d, h = SIZE_CODES[code]
            z0 = 0.002 + 0.006 * block
            for dr in (-0.5e-3, 0.0):
                for dz in (0.0, 0.5e-3):
                    particles.append(Particle(material, code, d, h, surface + dr, z0 + dz))
            block += 1
    if "rpm" in overrides:
        spin = Spin(rpm=overrides["rpm"])
    else:
        spin = Spin(
            g_level=overrides.get("g_level", 280.0),
            radius=overrides.get("spin_radius", PIPE_INNER_RADIUS),
        )
    temperature = overrides.get("temperature")
    if temperature == "solved":
        temperature = solved_thermal_domain(surface)
    elif temperature is None:
        temperature = paper_temperature_history(
            # a bad t_end is reported by Scene.validate, not by the history's construction
            t_end=t_end if isinstance(t_end, int | float) and 0 < t_end < 1e9 else 3.0,
            peak=overrides.get("peak_temperature", PEAK_TEMPERATURE),
        )
    viscosity = overrides.get("viscosity", "literature")
    return Scene(
        particles=tuple(particles),
        materials=paper_materials(viscosity),
        spin=spin,
        pellet=Pellet(surface, PIPE_INNER_RADIUS),
        temperature=temperature,
        dt=overrides.get("dt", 1e-6),
        t_end=t_end,
        output_interval=overrides.get("output_interval", 1e-3),
        integrator=overrides.get("integrator", "forward_euler"),
        gravity=overrides.get("gravity", 9.80665),
        kernel=overrides.get("kernel", "revised_gaussian"),
        name="centrifugal_thermite",
        notes=(f"viscosity parameter set: {viscosity}", temperature.note),
    )
