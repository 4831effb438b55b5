"""The solved temperature: reaction front speed, lumped cooling, energy balance, the solved paper scene."""

from __future__ import annotations

import math

import numpy as np
import polars as pl
import pytest
import shsph
from shsph.heat import HeatProblem, Reaction, SolvedTemperature, lattice

R_GAS = shsph.materials.GAS_CONSTANT


@pytest.mark.parametrize(("ze", "laplacian"), [(3.0, "brookshaw"), (5.0, "brookshaw"), (4.0, "msph")])
def test_combustion_front_speed(ze, laplacian):
    """1D planar front, n = 1: within 2% of u^2 = (2 - n) kappa k0 exp(-E/(R Tc)) / Ze."""
    t0, dtemp = 300.0, 1700.0
    tc = t0 + dtemp
    rho, cp, k = 4000.0, 800.0, 32.0
    kappa = k / (rho * cp)
    e = ze * R_GAS * tc**2 / dtemp
    k0 = 1e3
    u = math.sqrt(kappa * k0 * math.exp(-e / (R_GAS * tc)) / ze)
    ell = kappa / u
    dx = 0.1 * ell  # the issue asks for dx <= 0.2 kappa / u
    n = 800
    x = np.arange(n) * dx
    burnt = x < 5 * ell
    problem = HeatProblem(
        points=x, h=1.2 * dx, rho=rho, heat_capacity=cp, conductivity=k,
        initial=np.where(burnt, tc, t0), conversion=np.where(burnt, 1.0, 0.0),
        reaction=Reaction(heat=cp * dtemp, k0=k0, activation_energy=e, order=1.0),
        fixed=(np.arange(n) < 2) | (np.arange(n) >= n - 2), laplacian=laplacian,
    )  # fmt: skip
    solver = problem.solver()
    dt = 0.4 * min(solver.gershgorin_dt(), 0.5 * dx * dx / kappa)
    t_end = 0.6 * n * dx / u
    times, pos = [], []
    while solver.state()[0] < t_end:
        solver.advance(100, dt)
        a = solver.conversion()
        j = int(np.flatnonzero(a >= 0.5).max())
        times.append(solver.state()[0])
        pos.append(x[j] + (a[j] - 0.5) / (a[j] - a[j + 1]) * dx)
    times_a, pos_a = np.array(times), np.array(pos)
    tail = times_a > 0.4 * t_end
    speed = np.polyfit(times_a[tail], pos_a[tail], 1)[0]
    assert speed / u == pytest.approx(1.0, abs=0.02)
    assert np.all((solver.conversion() >= 0) & (solver.conversion() <= 1))


def lumped_scene(t_end=0.5):
    """Uniform initial temperature and uniform surface loss on every thermal
    particle: the solved temperature must follow dT/dt = -(A/V) h_c (T - T_a) / (rho c)."""
    base = shsph.cases.centrifugal_thermite(t_end=t_end, dt=1e-5)
    pts = lattice(0.0215, 0.0345, 0.0, 0.036, 1e-3)
    problem = HeatProblem(
        points=pts, h=1.2e-3, rho=4000.0, heat_capacity=800.0, conductivity=47.0, initial=3103.15,
        area_per_volume=100.0, h_conv=3.2e3, emissivity=0.0, ambient=300.0, geometry="axisymmetric",
    )  # fmt: skip
    return base.replace(temperature=SolvedTemperature(problem, heat_dt=1e-4))


def test_lumped_cooling_matches_exponential():
    scene = lumped_scene()
    res = shsph.run(scene)
    rate = 100.0 * 3.2e3 / (4000.0 * 800.0)  # 1/s
    h = res.history.filter(pl.col("particle") == 8)
    exact = 300.0 + (3103.15 - 300.0) * np.exp(-rate * h["time"].to_numpy())
    # forward Euler with heat_dt = 1e-4 s: relative error ~ rate * dt / 2 * rate t
    np.testing.assert_allclose(h["temperature"].to_numpy(), exact, rtol=2e-4)
    energy = res.diagnostics["energy"]
    assert abs(energy["relative_residual"]) < 1e-12
    assert energy["lost"] > 0
    assert energy["released"] == 0


@pytest.fixture(scope="module")
def solved():
    return shsph.run(shsph.cases.centrifugal_thermite(temperature="solved"))


def test_solved_paper_scene_properties(solved):
    s = solved.summary
    h = solved.history
    assert not h.select(pl.col(pl.Float64).is_nan().any()).to_numpy().any()
    first = h.filter((pl.col("time") == 0) & pl.col("viscosity").is_not_null())
    for material in ("iron", "alumina"):
        v = dict(
            first.filter(pl.col("material") == material)
            .group_by("size_code")
            .agg(pl.col("velocity").mean())
            .iter_rows()
        )
        assert v["dp2"] > v["dp1"] > v["dp3"]
    arrest = {(m, c): t for m, c, t in s.select("material", "size_code", "arrest_time").iter_rows()}
    depth = {(m, c): d for m, c, d in s.select("material", "size_code", "infiltration_depth").iter_rows()}
    for code in ("dp1", "dp2", "dp3"):
        iron_arrest = arrest[("iron", code)] if arrest[("iron", code)] is not None else math.inf
        assert arrest[("alumina", code)] < iron_arrest
        assert depth[("iron", code)] >= depth[("alumina", code)]
    moving = h.filter(pl.col("viscosity").is_not_null())
    err = (moving["velocity"] - moving["velocity_exact"]).abs().max()
    # temperatures vary in space here, so V is no longer exactly linear within a
    # group: measured ~1.4e-7 of the peak, against the 1%
    assert err <= 0.01 * moving["velocity_exact"].abs().max()
    assert err <= 1e-5 * moving["velocity_exact"].abs().max()
    energy = solved.diagnostics["energy"]
    assert abs(energy["relative_residual"]) < 1e-12  # conduction is conservative
    assert energy["final"] < energy["initial"]


def test_solved_domain_must_cover_particles():
    base = shsph.cases.centrifugal_thermite(t_end=0.01)
    pts = lattice(0.030, 0.0345, 0.0, 0.036, 1e-3)  # misses the molten particles at 24 mm
    problem = HeatProblem(pts, 1.2e-3, 4000.0, 800.0, 47.0, 3000.0, geometry="axisymmetric")
    with pytest.raises(shsph.InputError, match=r"particles\[5\]"):
        shsph.run(base.replace(temperature=SolvedTemperature(problem)))


def test_stiff_thermal_cloud_is_refused_before_the_run():
    # found by fuzzing: with heat_dt=None and a thermal cloud whose stable step is below the scene's dt,
    # the heat balance was stepped with the scene's dt anyway and blew up (a negative temperature
    # at step 283); now refused up front, naming dt and the limit
    base = shsph.cases.centrifugal_thermite(sizes=["dp1"], t_end=0.01, dt=1e-5)
    pts = lattice(0.0, 0.035, -0.03, 0.03, 1.75e-3)
    problem = HeatProblem(pts, 3e-3, 4000.0, 800.0, 1e6, 3103.15, geometry="axisymmetric")
    stable = problem.solver().stability()["stable_dt_explicit"]
    assert stable < 1e-5
    with pytest.raises(shsph.InputError, match="thermal cloud's explicit stability limit") as info:
        shsph.run(base.replace(temperature=SolvedTemperature(problem)))
    assert info.value.field == "dt"
    # a scene step within the limit runs
    res = shsph.run(base.replace(dt=stable / 2, t_end=200 * stable, temperature=SolvedTemperature(problem)))
    assert res.history["temperature"].is_finite().all()


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"conductivity": -1.0}, "conductivity"),
        ({"rho": 0.0}, "rho"),
        ({"initial": np.nan}, "initial"),
        ({"conversion": 1.5}, "conversion[0]"),
        ({"emissivity": 2.0}, "losses.emissivity[0]"),
        ({"laplacian": "magic"}, "laplacian"),
        (
            {
                "geometry": "axisymmetric",
                "laplacian": "brookshaw",
                "points": np.column_stack([np.linspace(0, 1, 10), np.zeros(10)]),
            },
            "points[0, 0]",
        ),
    ],
)
def test_bad_heat_problem_names_the_field(change, field):
    args = {
        "points": np.linspace(0, 1, 20), "h": 0.06, "rho": 1.0, "heat_capacity": 1.0,
        "conductivity": 1.0, "initial": 300.0, **change,
    }  # fmt: skip
    with pytest.raises(shsph.InputError) as info:
        HeatProblem(**args).solver()
    assert info.value.field == field


def test_stiff_source_stays_bounded():
    x = np.linspace(0, 0.05, 51)
    p = HeatProblem(
        x, 1.2e-3, 4000.0, 800.0, 32.0, 1500.0, conversion=0.0,
        reaction=Reaction(heat=800.0 * 1700.0, k0=1e30, activation_energy=1e5),
    )  # fmt: skip
    s = p.solver()
    s.advance(200, 1e-3)
    assert np.all(np.isfinite(s.temperature()))
    assert s.temperature().max() <= 1500 + 1700 + 1e-6


def _rod(n: int = 50) -> HeatProblem:
    # unit diffusivity, ends held at 1000 K: the excess 700 sin(pi x) decays as exp(-pi^2 t)
    x = np.linspace(0.0, 1.0, n)
    fixed = np.zeros(n, dtype=bool)
    fixed[[0, -1]] = True
    return HeatProblem(x, 1.3 / (n - 1), 1.0, 1.0, 1.0, 1000.0 + 700.0 * np.sin(np.pi * x), fixed=fixed)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"t_end": 10.0, "max_steps": 1000}, "dt"),  # 38,309 explicit steps
        ({"t_end": 10.0, "dt": 1.0, "subcycle": True, "max_steps": 1000}, "dt"),  # substeps count too
        ({"t_end": 1e300, "max_steps": 10**9}, "dt"),  # a step count beyond any budget: refused at once
        ({"t_end": math.nan}, "t_end"),
        ({"t_end": -1.0}, "t_end"),
        ({"t_end": 1.0, "dt": math.inf}, "dt"),
        ({"t_end": 1.0, "max_steps": 0}, "max_steps"),
    ],
)
def test_solve_refuses_unbounded_or_bad_runs(kwargs, field):
    # found by fuzzing: solve(dt="auto") on a stiff problem had no bound on its number of steps
    t_end = kwargs.pop("t_end")
    with pytest.raises(shsph.InputError) as info:
        _rod().solve(t_end, **kwargs)
    assert info.value.field == field
    if field == "dt" and "max_steps" in kwargs:
        assert f"max_steps = {kwargs['max_steps']}" in str(info.value)


@pytest.mark.parametrize("integrator", ["backward_euler", "crank_nicolson"])
def test_stiff_problem_within_max_steps_runs_implicitly(integrator):
    # the refusal's advice works: 10 implicit steps of 1 s. Each step multiplies the sin(pi x) mode by
    # 1 / (1 + lam) (backward Euler) or (1 - lam / 2) / (1 + lam / 2) (Crank-Nicolson), lam ~ pi^2 (the
    # discrete eigenvalue is within 5% of it). (Crank-Nicolson used to stop with "BiCGStab did not
    # converge" at step 9, a breakdown of the iteration, now restarted.)
    temp, steps, dt = _rod().solve(10.0, dt=1.0, integrator=integrator, max_steps=1000)
    assert (steps, dt) == (10, 1.0)
    lam = np.array([0.95, 1.05]) * math.pi**2
    factor = 1 / (1 + lam) if integrator == "backward_euler" else np.abs((1 - lam / 2) / (1 + lam / 2))
    assert np.abs(temp - 1000.0).max() < 700.0 * factor.max() ** 10 + 1e-9


def test_solve_in_chunks_is_bit_identical_to_one_advance():
    # solve() marches in chunks of ~2e7 particle-updates so Ctrl-C is seen; the chunks must not change a bit
    n = 10_000
    problem = _rod(n)
    temp, steps, dt = problem.solve(3e-5)
    assert steps * n > 2 * 20_000_000, steps  # at least two chunk boundaries
    solver = problem.solver()
    solver.advance(steps, dt)
    assert np.array_equal(temp, solver.temperature())


def _shuffled_problems(h_ratio=1.2, walls=True, **kwargs):
    """The same heat problem on a lattice listed row by row and shuffled."""
    n = 24
    pts = lattice(0.0, 1.0, 0.0, 1.0, 1 / n)
    rim = (pts[:, 0] < 1e-9) | (pts[:, 0] > 1 - 1e-9) | (pts[:, 1] < 1e-9) | (pts[:, 1] > 1 - 1e-9)
    init = 300.0 + 100.0 * np.sin(np.pi * pts[:, 0]) * np.sin(np.pi * pts[:, 1])
    rho = 1.0 + pts[:, 0]  # per particle: must follow its particle
    perm = np.random.default_rng(5).permutation(len(pts))

    def make(order):
        extra = {k: (v[order] if isinstance(v, np.ndarray) else v) for k, v in kwargs.items()}
        fixed = rim[order] if walls else None
        return HeatProblem(pts[order], h_ratio / n, rho[order], 1.0, 1.0, init[order], fixed=fixed, **extra)

    return make(np.arange(len(pts))), make(perm), perm


@pytest.mark.parametrize("integrator", ["forward_euler", "ssp_rk3", "crank_nicolson", "backward_euler"])
def test_a_shuffled_cloud_gives_the_same_bits_in_its_own_order(integrator):
    # the solver renumbers particles in bands along the longest axis: a
    # shuffled lattice is renumbered row by row, as the ordered one is
    ordered, shuffled, perm = _shuffled_problems()
    dt: float | str = "auto" if integrator in ("forward_euler", "ssp_rk3") else 2e-3
    a = ordered.solve(0.01, dt, integrator)[0]
    b = shuffled.solve(0.01, dt, integrator)[0]
    assert np.array_equal(b, a[perm])
    assert ordered.solver().stability() == shuffled.solver().stability()


def test_a_shuffled_cloud_names_the_input_particle_in_errors():
    # one particle radiates to 0 K far faster than conduction can follow
    n_pts = 25 * 25
    area = np.zeros(n_pts)
    ordered, _, perm = _shuffled_problems()
    bad = int(np.flatnonzero(~np.asarray(ordered.fixed))[100])
    area[bad] = 1e9
    ordered, shuffled, perm = _shuffled_problems(area_per_volume=area, emissivity=1.0, ambient=1.0)
    with pytest.raises(shsph.NumericalError) as one:
        ordered.solve(0.01, "auto")
    with pytest.raises(shsph.NumericalError) as two:
        shuffled.solve(0.01, "auto")
    assert one.value.particle == bad
    assert perm[two.value.particle] == bad
    assert (one.value.step, one.value.field) == (two.value.step, two.value.field)
    # a growing mode (the paper's operator, free edges): the same particles, by the input's numbers
    ordered, shuffled, perm = _shuffled_problems(h_ratio=2.0, walls=False, laplacian="msph")
    with pytest.raises(shsph.UnstableOperatorError) as three:
        ordered.solve(0.01, 1e-5)
    with pytest.raises(shsph.UnstableOperatorError) as four:
        shuffled.solve(0.01, 1e-5)
    assert [int(perm[p]) for p in four.value.particles] == list(three.value.particles)


def test_a_fixed_particle_needs_no_stencil():
    # a Dirichlet particle's row is never read: its stencil is not solved, so an
    # isolated one (no neighbour in reach) does not fail the build; a free one does
    side = 12
    pts = np.vstack([lattice(0.0, 1.0, 0.0, 1.0, 1 / side), [[5.0, 5.0]]])
    n = len(pts)
    init = np.full(n, 300.0)
    edge = (pts[:, 0] < 1e-9) | (pts[:, 0] > 1 - 1e-9) | (pts[:, 1] < 1e-9) | (pts[:, 1] > 1 - 1e-9)
    edge[-1] = True
    held = HeatProblem(pts, 1.2 / side, 1.0, 1.0, 1.0, init, fixed=edge, laplacian="msph")
    temp, _, _ = held.solve(1e-3, 1e-5, "forward_euler")
    assert temp[-1] == 300.0
    assert np.all(np.isfinite(temp))
    edge[-1] = False
    free = HeatProblem(pts, 1.2 / side, 1.0, 1.0, 1.0, init, fixed=edge, laplacian="msph")
    with pytest.raises(shsph.IllConditionedError) as err:
        free.solver()
    assert err.value.particle == n - 1


def test_implicit_steps_name_their_linear_solver_and_agree():
    """A small cloud's Crank-Nicolson steps use the banded LU, a 64 x 64 one
    the sparse (nested-dissection) LU; the same physics either way: the
    sin-sin decay's error at the larger size is below the smaller one's."""
    results = {}
    for side in (20, 64):
        dx = 1.0 / side
        pts = lattice(0.0, 1.0, 0.0, 1.0, dx)
        x, y = pts[:, 0], pts[:, 1]
        edge = 0.5 * dx
        fixed = (x < edge) | (x > 1 - edge) | (y < edge) | (y > 1 - edge)
        shape = np.where(fixed, 0.0, np.sin(np.pi * x) * np.sin(np.pi * y))
        solver = HeatProblem(pts, 1.2 * dx, 1.0, 1.0, 1.0, 1.0 + shape, fixed=fixed).solver()
        assert solver.implicit_solver() is None
        solver.advance(1, 1e-4)  # forward Euler: no implicit solve
        assert solver.implicit_solver() is None
        solver.advance(8, 0.05 / 8, "crank_nicolson")
        exact = 1.0 + shape * math.exp(-2 * math.pi**2 * (0.05 + 1e-4))
        results[side] = (solver.implicit_solver(), float(np.abs(solver.temperature() - exact).max()))
    assert results[20][0] == "banded_lu"
    assert results[64][0] == "sparse_lu"
    assert results[64][1] < 0.5 * results[20][1] < 5e-3


def test_the_quartic_laplacian_is_fourth_order_on_the_bessel_case():
    """The quartic form with Crank-Nicolson at dt = 0.5 dx^2 on the Bessel
    case (axisymmetric, the axis included): observed order >= 3.5 over 8-16
    cells, 1e-4 reached by 10 cells (the default form needs ~50 for its
    spatial error, see the next assertion), on the banded factor."""
    from shsph import validation

    quartic = validation.bessel((8, 10, 12, 16), laplacian="quartic")
    assert validation.observed_order(quartic) > 3.5
    errs = quartic["error_l2"].to_list()
    assert errs[1] < 1e-4
    assert errs[-1] < 1e-5
    # the default Laplacian's error at 16 cells at the same small step: 100x larger
    default = validation.bessel((16,), dt=0.5 / 16**2)
    assert default["error_l2"][0] > 100 * errs[-1]
    dx = 1.0 / 10
    pts = lattice(0.0, 1.0, 0.0, 1.0, dx)
    fixed = (pts[:, 0] > 1 - dx / 2) | (pts[:, 1] < dx / 2) | (pts[:, 1] > 1 - dx / 2)
    solver = HeatProblem(
        pts, 1.6 * dx, 1.0, 1.0, 1.0, 1.0, fixed=fixed, geometry="axisymmetric", laplacian="quartic"
    ).solver()
    solver.advance(2, 0.005, "crank_nicolson")
    assert solver.implicit_solver() == "banded_lu"
    assert solver.stability()["max_real_eigenvalue"] < 0


def test_the_quartic_laplacian_at_too_small_h_falls_back_to_the_default_rows():
    """At h = 1.2 dx the quartic fits are refused (too few neighbours in
    general position): every row is the default's, the same bits."""
    dx = 1.0 / 12
    pts = lattice(0.0, 1.0, 0.0, 1.0, dx)
    values = np.sin(pts[:, 0]) * np.cos(pts[:, 1])
    quartic = shsph.Operators(pts, 1.2 * dx, laplacian="quartic").laplacian(values)
    default = shsph.Operators(pts, 1.2 * dx).laplacian(values)
    assert np.array_equal(quartic, default)
    wide = shsph.Operators(pts, 1.6 * dx, laplacian="quartic").laplacian(values)
    assert not np.array_equal(wide, shsph.Operators(pts, 1.6 * dx).laplacian(values))


def test_a_fixed_mask_may_be_any_array_or_sequence_of_flags():
    # a bool array goes to the core as it is, other masks flag by flag: the
    # same bits whichever is given; a mask of the wrong length names `fixed`
    side = 14
    pts = lattice(0.0, 1.0, 0.0, 1.0, 1 / side)
    x, y = pts[:, 0], pts[:, 1]
    edge = (x < 1e-9) | (x > 1 - 1e-9) | (y < 1e-9) | (y > 1 - 1e-9)
    init = 300.0 + 50.0 * np.sin(np.pi * x) * np.sin(np.pi * y)
    k = 1.0 + x  # not uniform: every conduction form scales its rows
    wide = np.zeros(2 * len(edge), dtype=bool)
    wide[::2] = edge
    for laplacian in ("default", "msph", "brookshaw"):
        temps = []
        for mask in (edge, list(edge), edge.astype(np.int64), wide[::2], [int(f) for f in edge]):
            prob = HeatProblem(pts, 1.2 / side, 1.0, 1.0, k, init, fixed=mask, laplacian=laplacian)
            temps.append(prob.solve(1e-3, 1e-5, "forward_euler")[0])
        assert np.all(temps[0][edge] == init[edge]), laplacian
        assert not np.all(temps[0] == init), laplacian
        for t in temps[1:]:
            assert np.array_equal(t, temps[0]), laplacian
    for short in (edge[:-1], list(edge[:-1])):
        with pytest.raises(shsph.InputError) as info:
            HeatProblem(pts, 1.2 / side, 1.0, 1.0, k, init, fixed=short).solver()
        assert info.value.field == "fixed"
