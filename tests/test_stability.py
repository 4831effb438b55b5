"""Issue 4: a heat solver that cannot blow up, and exact-solution validation."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
import shsph
from shsph import validation
from shsph.demo import jittered_lattice
from shsph.heat import HeatProblem, lattice


def cloud(kind, n=13):
    if kind == "lattice":
        return jittered_lattice(n, 0.0)
    if kind == "jittered":
        return jittered_lattice(n, 0.3, seed=4)
    return np.random.default_rng(8).uniform(0, 1, (n * n, 2)), 1.0 / (n - 1)


@pytest.mark.parametrize("kind", ["lattice", "jittered", "random"])
@pytest.mark.parametrize("geometry", ["planar", "axisymmetric"])
@pytest.mark.parametrize("ratio", [1.0, 1.5, 2.5])
def test_default_laplacian_is_stable(kind, geometry, ratio):
    pts, dx = cloud(kind)
    if geometry == "axisymmetric":
        pts = np.abs(pts)
        if kind == "jittered":
            pts[::13, 0] = 0.0  # particles exactly on the axis
    h = (ratio + (0.5 if kind == "random" else 0.0)) * dx
    # (h = dx leaves corners 5 neighbours: their MSPH derivatives fall back; the
    # default Laplacian does not need them)
    ops = shsph.Operators(pts, h, geometry=geometry, on_ill_conditioned="fallback")
    fixed = (pts[:, 0] > 1 - 0.5 * dx) | (pts[:, 1] < 0.5 * dx) | (pts[:, 1] > 1 - 0.5 * dx)
    s = ops.stability(fixed=fixed)
    assert s["max_real_eigenvalue"] <= 1e-10 * s["spectral_radius"]
    assert s["mode_particles"] == []
    # forward Euler at 0.9 of the reported step: bounded for 10,000 steps
    core = ops._core
    t = np.where(fixed, 0.0, np.random.default_rng(1).uniform(0, 1, len(ops)))
    start = np.abs(t).max()
    dt = 0.9 * s["stable_dt_explicit"]
    for _ in range(100):
        for _ in range(100):
            t = t + dt * np.where(fixed, 0.0, core.laplacian(t))
    assert np.abs(t).max() <= start * (1 + 1e-9)


def test_direct_msph_form_is_reported_unstable():
    pts, dx = jittered_lattice(17, 0.0)
    s = shsph.Operators(pts, 2.0 * dx, laplacian="msph").stability()
    assert s["max_real_eigenvalue"] > 0
    assert len(s["mode_particles"]) > 0
    # and the heat solver refuses to march it
    p = HeatProblem(pts, 2.0 * dx, 1.0, 1.0, 1.0, 300.0, laplacian="msph")
    with pytest.raises(shsph.UnstableOperatorError) as info:
        p.solve(0.01, 1e-5)
    err = info.value
    assert err.growth_rate > 0
    assert err.h_over_dx == pytest.approx(2.0, rel=0.1)
    assert len(err.particles) > 0
    assert "h/dx" in str(err)
    # the implicit integrators too: Gershgorin cannot exclude the mode, the full check finds it
    for integrator in ("crank_nicolson", "backward_euler"):
        with pytest.raises(shsph.UnstableOperatorError):
            p.solve(0.01, 1e-3, integrator)


@pytest.mark.parametrize("case", [validation.bessel, validation.sin_sin])
@pytest.mark.parametrize("integrator", ["forward_euler", "crank_nicolson"])
def test_second_order_in_space(case, integrator):
    frame = case((10, 20, 40), integrator=integrator)
    assert validation.observed_order(frame) >= 1.8
    assert frame["error_l2"].is_sorted(descending=True)


def test_crank_nicolson_far_beyond_the_explicit_limit():
    n = 20
    dx = 1.0 / n
    limit = (
        HeatProblem(lattice(0, 1, 0, 1, dx), 1.2 * dx, 1.0, 1.0, 1.0, 1.0)
        .solver()
        .stability()["stable_dt_explicit"]
    )
    big = validation.sin_sin((n,), integrator="crank_nicolson", dt=100 * limit, t_end=400 * limit)
    assert big["dt"][0] == pytest.approx(100 * limit)
    assert big["steps"][0] == 4
    assert np.isfinite(big["error_max"][0])
    assert big["error_max"][0] < 1.0  # bounded by the initial amplitude
    ten = validation.sin_sin((n,), integrator="crank_nicolson", dt=10 * limit)
    explicit = validation.sin_sin((n,), integrator="forward_euler")
    # reported side by side in README.md; CN at 10x the limit is within 4x of FE's error
    assert ten["error_l2"][0] < 4 * explicit["error_l2"][0]


def test_explicit_step_above_the_limit_is_refused():
    n = 10
    p = HeatProblem(lattice(0, 1, 0, 1, 0.1), 0.12, 1.0, 1.0, 1.0, 1.0)
    limit = p.solver().stability()["stable_dt_explicit"]
    with pytest.raises(shsph.InputError, match="stability limit") as info:
        p.solve(0.01, 3 * limit)
    assert info.value.field == "dt"
    assert f"{limit:.6e}".split("e")[0] in str(info.value)
    temp, _, _ = p.solve(0.01, 3 * limit, subcycle=True)
    assert np.all(np.isfinite(temp))
    assert n == 10


@pytest.mark.parametrize("dt", [1e-6, 1e-4, 1e-3])
def test_settling_exact_for_constant_viscosity_at_any_step(dt):
    temp = shsph.PrescribedTemperature(np.array([0.0, 1.0]), np.array([2900.0, 2900.0]))
    scene = shsph.cases.centrifugal_thermite(
        temperature=temp, integrator="exponential", dt=dt, t_end=0.2, output_interval=max(dt, 1e-3),
        sizes=["dp3"], pellet_thickness=0.03,
    )  # fmt: skip
    res = shsph.run(scene)
    h = res.history.filter(pl.col("material") == "alumina", ~pl.col("at_boundary"))
    mat = scene.materials["alumina"]
    omega2 = scene.spin.omega**2
    g = scene.gravity
    k = 70e-6**2 * (mat.rho_particle - mat.rho_melt) / (18 * float(mat.viscosity(2900.0)))
    r0 = h["r"] - h["displacement"]
    exact = (r0 + g / omega2) * np.exp(k * omega2 * h["time"]) - g / omega2
    rel = ((h["r"] - exact).abs() / (exact - r0).abs().clip(lower_bound=1e-300)).filter(h["time"] > 0)
    assert rel.max() < 1e-9


def test_three_million_steps_stay_finite():
    res = shsph.run(shsph.cases.centrifugal_thermite())
    assert res.diagnostics["steps"] == 3_000_000
    assert res.history.select(pl.col(pl.Float64).is_finite().all()).to_numpy().all()


def test_validation_settling_frames():
    const = validation.settling(dts=(1e-4, 1e-5), varying=False)
    exp = const.filter(pl.col("integrator") == "exponential")
    assert (exp["error_max"] < 1e-9).all()  # exact for constant viscosity at any step
    fe = const.filter(pl.col("integrator") == "forward_euler").sort("dt")
    assert fe["error_max"][0] < fe["error_max"][1]  # first order in dt
    varying = validation.settling(dts=(1e-3, 1e-4), varying=True)
    assert set(varying.columns) >= {"case", "integrator", "dt", "steps", "error_max", "wall_time"}
    assert (varying["error_max"] < 2e-2).all()
    # mid-step viscosity: the exponential integrator is second order for a smooth history
    e = varying.filter(pl.col("integrator") == "exponential").sort("dt")["error_max"]
    assert e[1] / e[0] > 50  # 10x dt -> ~100x error
    assert e[0] < 1e-6


def test_validation_quadratic_frame():
    q = validation.quadratic((10, 20))
    assert (q["derivatives_error"] < 1e-9).all()
    assert (q["msph_laplacian_error"] < 1e-9).all()
    assert (q["default_laplacian_error"] < 1e-6).all()
    assert (q["feasible_fraction"] > 0.5).all()
