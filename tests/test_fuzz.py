"""Random inputs: every case returns finite results or raises a shsph.ShsphError
whose message names the field; never a panic (an "internal error"), a crash,
a hang or a non-finite number returned as a result.

Profiles: SHSPH_HYPOTHESIS=ci (default, 60 examples per test) or large (2000).
SHSPH_FUZZ_REPORT=PATH writes the examples run and the error classes reached
(JSON) when the module finishes.
"""

from __future__ import annotations

import json
import math
import os
import string
from collections import Counter
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import shsph
from hypothesis import given
from hypothesis import strategies as st
from shsph.config import scene_from_toml
from shsph.heat import HeatProblem, Reaction, SolvedTemperature

KINDS = ["uniform", "clustered", "collinear", "duplicated", "lattice", "offset"]
# junk floats that inputs must survive
JUNK = [math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 1e-320, 1e308, -1e308, 5e-324]

VALUE_JUNK = (math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 1e-320, 1e100, 5e-324)

EXAMPLES: Counter[str] = Counter()
ERRORS: Counter[str] = Counter()
FIELDS: dict[str, set[str]] = {}


@pytest.fixture(autouse=True)
def _report():
    yield
    # rewritten after every test: a report survives an interrupted session
    path = os.environ.get("SHSPH_FUZZ_REPORT")
    if path:
        report = {
            "profile": os.environ.get("SHSPH_HYPOTHESIS", "ci"),
            "examples": dict(EXAMPLES),
            "errors": dict(ERRORS),
            "error_classes": sorted({k.split(":")[1] for k in ERRORS}),
            "fields": {k: sorted(v) for k, v in FIELDS.items()},
        }
        Path(path).write_text(json.dumps(report, indent=1))


def reached(test: str, exc: shsph.ShsphError) -> None:
    """Check the error is a proper one (names its field; no panic) and count it."""
    message = str(exc)
    assert message, "an error without a message"
    assert "internal error" not in message, f"a Rust panic reached Python: {message}"
    cls = type(exc).__name__
    assert cls != "ShsphError", f"a bare ShsphError (a caught panic?): {message}"
    if isinstance(exc, shsph.InputError):
        assert exc.field, f"an InputError without a field: {message}"
        base = exc.field.split("[")[0]
        assert base in message, f"the message does not name the field {exc.field!r}: {message}"
        FIELDS.setdefault(test, set()).add(base)
    elif isinstance(exc, shsph.IllConditionedError):
        assert exc.particle >= 0
        assert f"particle {exc.particle}" in message
    elif isinstance(exc, shsph.NumericalError):
        assert exc.field
        assert exc.field in message
    elif isinstance(exc, shsph.UnstableOperatorError):
        assert "growing mode" in message
    ERRORS[f"{test}:{cls}"] += 1


def finite_frame(frame: pl.DataFrame, allow_null: tuple[str, ...] = ()) -> None:
    for name in frame.columns:
        col = frame[name]
        if col.dtype == pl.Float64:
            if name not in allow_null:
                assert col.null_count() == 0, name
            assert np.isfinite(col.drop_nulls().to_numpy()).all(), name


@st.composite
def clouds(draw, max_points: int = 10_000):
    n = min(max_points, int(10 ** draw(st.floats(0, math.log10(max_points)))))
    dim = draw(st.sampled_from([1, 2, 3]))
    kind = draw(st.sampled_from(KINDS))
    if kind in ("collinear", "offset"):
        # degenerate neighbourhoods of every particle: the default Laplacian's
        # NNLS build takes ~30 s at 300 such points (reported; see
        # test_default_laplacian_on_degenerate_clouds_is_slow): keep them small
        n = min(n, 120)
    if kind == "clustered":
        # n / 3 neighbours each: the NNLS build grows ~k^2 per particle (2.3 s at 2000 in 3D)
        n = min(n, 2000)
    scale = 10.0 ** draw(st.integers(-8, 8))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if kind == "uniform":
        pts = rng.uniform(0, 1, (n, dim))
    elif kind == "clustered":
        pts = rng.normal(0, 0.01, (n, dim)) + rng.integers(0, 3, (n, 1))
    elif kind == "collinear":
        pts = np.outer(rng.uniform(0, 1, n), rng.uniform(-1, 1, dim))
    elif kind == "duplicated":
        base = rng.uniform(0, 1, (max(1, n // 3), dim))
        pts = base[rng.integers(0, base.shape[0], n)]
    elif kind == "offset":
        # a tiny cloud far from the origin: cancellation in every offset
        pts = 1e6 + rng.uniform(0, 1e-6, (n, dim))
    else:
        side = max(2, round(n ** (1 / dim)))
        g = np.arange(side, dtype=float) / side
        pts = np.array(np.meshgrid(*([g] * dim))).reshape(dim, -1).T
    h = draw(st.floats(1e-3, 2.0)) * scale / max(1.0, n ** (1 / dim))
    return pts * scale, h


@given(
    clouds(),
    st.sampled_from(["revised_gaussian", "cubic_spline", "wendland_c2"]),
    st.sampled_from([1, 2]),
    st.sampled_from(["error", "fallback"]),
    st.sampled_from(["default", "quartic", "msph"]),
    st.sampled_from(["planar", "axisymmetric"]),
)
def test_operators_never_panic_or_return_nonfinite(cloud, kernel, order, policy, laplacian, geometry):
    EXAMPLES["operators"] += 1
    pts, h = cloud
    if geometry == "axisymmetric":
        pts = np.abs(pts)
    try:
        ops = shsph.Operators(
            pts, h, kernel=kernel, order=order, on_ill_conditioned=policy, laplacian=laplacian,
            geometry=geometry,
        )  # fmt: skip
        f = np.sin(pts.sum(axis=1) / (h * 10 + 1e-300))
        d = ops.derivatives(f)
        lap = ops.laplacian(f)
    except shsph.ShsphError as exc:
        reached("operators", exc)
        return
    assert np.isfinite(d.to_numpy()).all()
    assert np.isfinite(lap).all()
    assert np.isfinite(ops.volumes).all()


# per-particle arrays with junk at random places
@st.composite
def junk_array(draw, n: int, good: tuple[float, float], junk: tuple[float, ...] = tuple(JUNK)):
    kind = draw(st.sampled_from(["scalar", "array", "short", "2d", "text"]))
    if kind == "scalar":
        return draw(st.one_of(st.floats(*good), st.sampled_from(JUNK)))
    if kind == "short":
        return np.ones(max(0, n - 1) if n > 1 else 2)
    if kind == "2d":
        return np.ones((n, 2))
    if kind == "text":
        return ["x"] * n
    arr = np.random.default_rng(draw(st.integers(0, 2**32 - 1))).uniform(*good, n)
    for _ in range(draw(st.integers(0, 3))):
        arr[draw(st.integers(0, n - 1))] = draw(st.sampled_from(junk))
    return arr


@given(st.data(), clouds(max_points=2000))
def test_junk_h_volumes_and_values(data, cloud):
    EXAMPLES["junk_h_volumes_values"] += 1
    pts, h = cloud
    n = pts.shape[0]
    h_arg = data.draw(st.one_of(st.just(h), junk_array(n, (0.5 * h, 2 * h))))
    vol = data.draw(st.one_of(st.none(), junk_array(n, (1e-3, 1.0))))
    # no values above 1e100: f / h^2 overflows to inf (see test_values_near_float_max_overflow)
    values = data.draw(junk_array(n, (-1.0, 1.0), VALUE_JUNK))
    try:
        ops = shsph.Operators(pts, h_arg, volumes=vol, on_ill_conditioned="fallback")
        d = ops.derivatives(values)
        lap = ops.laplacian(values)
    except shsph.ShsphError as exc:
        reached("junk_h_volumes_values", exc)
        return
    assert np.isfinite(d.to_numpy()).all()
    assert np.isfinite(lap).all()


@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=0, max_size=40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1, 2, 3]),
)
def test_junk_points_raise_input_errors(values, h, dim):
    EXAMPLES["junk_points"] += 1
    pts = np.array(values, dtype=float)
    # coordinates below 1e-100 in magnitude: see test_near_duplicate_tiny_points_give_nan
    pts[np.abs(pts) < 1e-100] = 0.0
    if dim > 1 and pts.size % dim == 0 and pts.size:
        pts = pts.reshape(-1, dim)
    try:
        ops = shsph.Operators(pts, h, on_ill_conditioned="fallback")
        out = ops.derivatives(np.ones(len(ops)))
    except shsph.ShsphError as exc:
        reached("junk_points", exc)
        return
    assert np.isfinite(out.to_numpy()).all()


FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(JUNK))

OVERRIDES = {
    "sizes": st.lists(st.sampled_from(["dp1", "dp2", "dp3", "dp9", ""]), max_size=4),
    "viscosity": st.sampled_from(["literature", "paper", "paper_literal", "honey"]),
    "g_level": st.one_of(st.floats(1.0, 1e4), FLOATS),
    "spin_radius": st.one_of(st.floats(1e-3, 1.0), FLOATS),
    "rpm": st.one_of(st.floats(1.0, 1e5), FLOATS),
    "dt": st.one_of(st.sampled_from([1e-6, 1e-5, 1e-4, 1e-3, 2.5e-4]), FLOATS),
    "t_end": st.one_of(st.sampled_from([0.01, 0.05, 0.1, 1e-3]), FLOATS),
    "output_interval": st.one_of(st.sampled_from([1e-3, 1e-4, 0.02]), FLOATS),
    "integrator": st.sampled_from(["forward_euler", "exponential", "rk4"]),
    "peak_temperature": st.one_of(st.floats(300.0, 5000.0), FLOATS),
    "pellet_thickness": st.one_of(st.floats(1e-4, 0.03), FLOATS),
    "kernel": st.sampled_from(["revised_gaussian", "cubic_spline", "wendland_c2", "box"]),
    "gravity": st.one_of(st.floats(-100.0, 100.0), FLOATS),
}


def run_small(scene: shsph.Scene) -> shsph.Result | None:
    """Run a validated scene if it is small enough for a fuzz example."""
    scene.validate()
    if scene.steps * len(scene.particles) > 3_000_000:
        return None
    return shsph.run(scene, progress=False)


@given(st.fixed_dictionaries({}, optional=OVERRIDES), st.booleans())
def test_random_scenes(overrides, solved):
    EXAMPLES["scenes"] += 1
    if solved:
        overrides["temperature"] = "solved"
    try:
        res = run_small(shsph.cases.centrifugal_thermite(**overrides))
    except shsph.ShsphError as exc:
        reached("scenes", exc)
        return
    if res is not None:
        finite_frame(res.history, allow_null=("viscosity",))
        assert res.history["time"].max() <= res.scene.t_end * (1 + 1e-12)


@st.composite
def particle_sets(draw):
    base = shsph.cases.centrifugal_thermite(t_end=0.005)
    n = draw(st.integers(0, 12))
    mats = [*base.materials, "copper"]
    parts = []
    for _ in range(n):
        parts.append(
            shsph.Particle(
                material=draw(st.sampled_from(mats)),
                size_code=draw(st.sampled_from(["dp1", "dp2", "x"])),
                diameter=draw(st.one_of(st.floats(1e-6, 1e-3), FLOATS)),
                h=draw(st.one_of(st.floats(1e-4, 1e-2), FLOATS)),
                r=draw(st.one_of(st.floats(0.0, 0.04), FLOATS)),
                z=draw(st.one_of(st.floats(-0.01, 0.01), FLOATS)),
            )
        )
    return base.replace(particles=tuple(parts))


@given(particle_sets())
def test_random_particle_sets(scene):
    EXAMPLES["particle_sets"] += 1
    try:
        res = run_small(scene)
    except shsph.ShsphError as exc:
        reached("particle_sets", exc)
        return
    assert res is not None
    finite_frame(res.history, allow_null=("viscosity",))


@given(
    st.integers(1, 60),
    st.sampled_from([1, 2]),
    st.fixed_dictionaries(
        {},
        optional={
            "rho": FLOATS,
            "heat_capacity": FLOATS,
            "conductivity": FLOATS,
            "initial": FLOATS,
            "conversion": FLOATS,
            "ambient": FLOATS,
            "h_conv": FLOATS,
            "emissivity": FLOATS,
        },
    ),
    st.booleans(),
    st.sampled_from(["forward_euler", "ssp_rk3", "backward_euler", "crank_nicolson"]),
    st.sampled_from(["default", "quartic", "msph", "brookshaw"]),
)
def test_random_heat_problems(n, dim, junk, reaction, integrator, laplacian):
    EXAMPLES["heat"] += 1
    x = np.linspace(0.0, 1.0, n) if dim == 1 else np.stack(np.meshgrid(*[np.linspace(0, 1, n)] * 2), -1)
    pts = x if dim == 1 else x.reshape(-1, 2)[: max(1, n * 4)]
    props = {"rho": 1.0, "heat_capacity": 1.0, "conductivity": 1.0, "initial": 1000.0} | junk
    try:
        problem = HeatProblem(
            points=pts, h=1.3 / max(1, n - 1), area_per_volume=1.0, laplacian=laplacian,
            reaction=Reaction(heat=1e3, k0=1e3, activation_energy=1e4, order=1.0) if reaction else None,
            **props,
        )  # fmt: skip
        dt: float | str = "auto" if integrator in ("forward_euler", "ssp_rk3") else 1e-3
        # a stiff problem marched explicitly is refused (InputError on dt) beyond max_steps
        t, _, _ = problem.solve(0.005, dt=dt, integrator=integrator, max_steps=20_000)
    except shsph.ShsphError as exc:
        reached("heat", exc)
        return
    assert np.isfinite(t).all()
    assert (t > 0).all()


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


TOML_VALUES = st.one_of(
    FLOATS,
    st.integers(-(2**63), 2**63 - 1),
    st.booleans(),
    st.text(string.printable, max_size=12),
    st.lists(st.one_of(st.floats(0, 5), st.sampled_from(["dp1", "dp2", "dp3"])), max_size=4),
)
TOML_KEYS = st.sampled_from(
    [*OVERRIDES, "case", "temperature", "bogus", "dt"]
)  # a temperature key outside its table is a type error


@st.composite
def toml_documents(draw):
    lines = []
    keys = draw(st.lists(TOML_KEYS, max_size=8, unique=True))
    for key in keys:
        value = draw(OVERRIDES[key]) if key in OVERRIDES and draw(st.booleans()) else draw(TOML_VALUES)
        if isinstance(value, list) and any(isinstance(x, float) and not math.isfinite(x) for x in value):
            value = [0.0]
        lines.append(f"{key} = {_toml_value(value)}")
    if draw(st.booleans()):
        lines.append("[temperature]")
        choice = draw(st.sampled_from(["inline", "csv", "junk"]))
        if choice == "inline":
            n = draw(st.integers(0, 5))
            ts = draw(st.lists(st.one_of(st.floats(0, 5), FLOATS), min_size=n, max_size=n))
            vs = draw(st.lists(st.one_of(st.floats(100, 4000), FLOATS), min_size=n, max_size=n))
            lines += [f"time = {_toml_value(ts)}", f"temperature = {_toml_value(vs)}"]
        elif choice == "csv":
            lines.append(f"csv = {_toml_value(draw(st.text(string.ascii_letters, max_size=8)))}")
        else:
            lines.append(
                f"{draw(st.sampled_from(['foo', 'time', 'csv']))} = {_toml_value(draw(TOML_VALUES))}"
            )
    if draw(st.booleans()):
        # a mangled document
        text = "\n".join(lines)
        cut = draw(st.integers(0, len(text)))
        return text[:cut] + draw(st.text(max_size=5)) + text[cut:]
    return "\n".join(lines)


@given(toml_documents())
def test_random_toml_documents(text):
    EXAMPLES["toml"] += 1
    try:
        scene = scene_from_toml(text, source="case.toml")
        res = run_small(scene)
    except shsph.ShsphError as exc:
        reached("toml", exc)
        return
    if res is not None:
        finite_frame(res.history, allow_null=("viscosity",))


@given(st.sampled_from(["prescribed", "solved"]), st.integers(1, 40), st.data())
def test_random_solved_temperature_scenes(kind, n, data):
    """Thermal clouds that may not cover the particles, junk heat_dt."""
    EXAMPLES["thermal_scenes"] += 1
    base = shsph.cases.centrifugal_thermite(sizes=["dp1"], t_end=0.01, dt=1e-5)
    r = np.linspace(data.draw(st.floats(0.0, 0.03)), 0.035, n)
    z = np.linspace(-0.01, 0.01, max(2, n // 4))
    pts = np.stack(np.meshgrid(r, z), -1).reshape(-1, 2)
    conductivity = data.draw(
        st.one_of(st.floats(0, 100), FLOATS, st.sampled_from([math.nan, math.inf, -1.0, 0.0, 1e200]))
    )
    problem = HeatProblem(
        pts, data.draw(st.floats(1e-4, 1e-2)), 4000.0, 800.0, conductivity, 3103.15, geometry="axisymmetric"
    )
    heat_dt = data.draw(st.one_of(st.none(), st.sampled_from([1e-5, 1e-4, 1.0]), FLOATS))
    scene = (
        base
        if kind == "prescribed"
        else base.replace(temperature=SolvedTemperature(problem, heat_dt=heat_dt))
    )
    try:
        res = run_small(scene)
    except shsph.ShsphError as exc:
        reached("thermal_scenes", exc)
        return
    assert res is not None
    finite_frame(res.history, allow_null=("viscosity",))


# Known defects the fuzzing found (strict xfail: they fail loudly once fixed).


def test_values_near_float_max_overflow():
    # found by fuzzing: finite values near f64::MAX used to give inf; now an InputError on `values`
    pts = np.random.default_rng(0).uniform(0, 1, (200, 2))
    ops = shsph.Operators(pts, 0.15)
    v = np.zeros(200)
    v[0] = 1e308
    with pytest.raises(shsph.InputError, match="values: the result overflows"):
        ops.laplacian(v)
    with pytest.raises(shsph.InputError, match="values: the result overflows"):
        ops.derivatives(v)
    v[0] = 1e300  # large but representable results are returned
    assert np.isfinite(ops.laplacian(v)).all()


_DEGENERATE = {
    # all particles neighbour each other in a 1e-6 h cluster far from the origin
    "cluster": (1e6 + np.random.default_rng(1).uniform(0, 1e-6, (150, 2)), 0.16),
    # a 1e-3 cluster at 1e6 (the quantisation of the coordinates shows)
    "far-offset": (1e6 + np.random.default_rng(2).uniform(0, 1e-3, (300, 2)), 0.5),
    # a line in 2D: the moment conditions across it cannot be met
    "collinear": (np.c_[np.linspace(0, 1, 200), np.zeros(200)], 1.0),
}


@pytest.mark.parametrize("name", sorted(_DEGENERATE))
def test_default_laplacian_on_degenerate_clouds_is_fast_and_stable(name):
    # found by fuzzing: the default (positive) Laplacian's active-set NNLS on the n x n normal equations
    # cost 5 ms to 60 ms a particle when hundreds of particles neighbour each other (30 s for 300
    # far-offset points, effectively a hang at 2000); the NNLS now works in the m-dimensional dual and
    # the moment system is scaled by the neighbourhood's extent. Bound: 50x the MSPH build + 0.2 s.
    import time

    pts, h = _DEGENERATE[name]
    t0 = time.perf_counter()
    shsph.Operators(pts, h, on_ill_conditioned="fallback", laplacian="msph")
    msph = time.perf_counter() - t0
    t0 = time.perf_counter()
    ops = shsph.Operators(pts, h, on_ill_conditioned="fallback")
    default = time.perf_counter() - t0
    assert default < 50 * msph + 0.2, (default, msph)
    # still an M-matrix: off-diagonals >= 0, rows summing to zero, finite
    indptr, indices, data = ops.laplacian_matrix()
    assert np.isfinite(data).all()
    rows = np.repeat(np.arange(len(pts)), np.diff(indptr.astype(np.int64)))
    off = rows != indices
    assert (data[off] >= 0).all()
    row_sum = np.bincount(rows, weights=data, minlength=len(pts))
    row_abs = np.bincount(rows, weights=np.abs(data), minlength=len(pts))
    assert (np.abs(row_sum) <= 1e-12 * row_abs).all()


def test_default_laplacian_scales_to_the_neighbourhood_of_a_tight_cluster():
    # a cluster 1e-6 h wide is an ordinary random cloud at its own scale: quadratics are reproduced
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 1e-6, (150, 2))
    ops = shsph.Operators(pts, 0.16, on_ill_conditioned="fallback")
    lap = ops.laplacian((pts**2).sum(axis=1) / 1e-12)  # exact: 4e12 everywhere
    exact = ops.diagnostics["laplacian_residual"].to_numpy() < 1e-9
    assert exact.sum() > 50, exact.sum()
    np.testing.assert_allclose(lap[exact], 4e12, rtol=1e-6)


def test_near_duplicate_tiny_points_give_nan():
    # found by fuzzing: a NaN inverse passed the condition check (f64::max drops NaN); now it falls back
    try:
        d = shsph.Operators(np.array([0.0, 0.0, 2.640651327926103e-149]), 1.0, on_ill_conditioned="fallback")
        out = d.derivatives(np.ones(3))
    except shsph.ShsphError:
        return
    assert np.isfinite(out.to_numpy()).all()
    assert d.diagnostics["order_used"].to_list() == [0, 0, 0]


def _returns_within(code: str, seconds: float) -> str:
    """Run ``code`` in a fresh interpreter; its stdout, or fail if it is still running after ``seconds``
    (a hang in the core cannot be interrupted from inside the test process)."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        out, _ = proc.communicate(timeout=seconds)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise AssertionError(f"still running after {seconds} s") from None
    assert proc.returncode == 0
    return out


def test_implicit_solve_with_huge_conductivity_hangs():
    # found by fuzzing: the spectrum check's QR iteration stalled on an overflowed Hessenberg matrix;
    # the Arnoldi now runs on the operator scaled by its Gershgorin radius; a non-finite estimate
    # is refused
    code = (
        "import numpy as np\n"
        "from shsph.heat import HeatProblem\n"
        "p = HeatProblem(np.linspace(0, 1, 10), 1.3 / 9, 1.0, 1.0, 1e200, 1000.0)\n"
        "try:\n    p.solve(0.005, dt=1e-3, integrator='backward_euler')\n"
        "except Exception as e:\n    print(type(e).__name__)\n"
    )
    assert "Error" in _returns_within(code, 5)


def test_stability_with_huge_diffusivity_hangs():
    # found by fuzzing; fixed: the stability estimate is scaled and refuses a non-finite result
    code = (
        "import numpy as np\n"
        "from shsph.heat import HeatProblem\n"
        "p = HeatProblem(np.linspace(0, 1, 10), 1.3 / 9, 1.0, 1.0, 1e200, 1000.0)\n"
        "try:\n    p.solver().stability()\n"
        "except Exception as e:\n    print(type(e).__name__)\n"
    )
    _returns_within(code, 5)


def test_stability_of_a_sparse_axisymmetric_cloud_returns():
    # found by the large fuzz profile: nalgebra's uncapped QR iteration never returned on the Arnoldi
    # matrix of this (finite, ordinary-looking) thermal cloud; the iteration is now capped, with the
    # Gershgorin bounds standing in if it does not converge
    code = (
        "import numpy as np\n"
        "from shsph.heat import HeatProblem\n"
        "r = np.linspace(0.0299, 0.035, 17); z = np.linspace(-0.01, 0.01, 4)\n"
        "pts = np.stack(np.meshgrid(r, z), -1).reshape(-1, 2)\n"
        "p = HeatProblem(pts, 2e-3, 4000.0, 800.0, 18.525549079982344, 3103.15, geometry='axisymmetric')\n"
        "s = p.solver().stability()\n"
        "print(s['stable_dt_explicit'], s['max_real_eigenvalue'])\n"
    )
    dt, max_real = (float(x) for x in _returns_within(code, 10).split())
    assert 0 < dt < math.inf
    assert max_real <= 1e-9 / dt  # the default operator is an M-matrix: no growing mode
