"""shsph.Operators: polynomial reproduction, convergence, shapes, diagnostics."""

from __future__ import annotations

import threading
import time

import numpy as np
import polars as pl
import polars.testing
import pytest
import shsph
from shsph.demo import jittered_lattice

COEFFS = [(1.0, -2.0, 0.5, 3.0, -1.5, 2.5), (-0.3, 0.7, 1.9, -0.8, 2.2, -1.1)]


def quadratic(c, p):
    x, y = p[:, 0], p[:, 1]
    one = np.ones_like(x)
    return {
        "f": c[0] + c[1] * x + c[2] * y + c[3] * x * x + c[4] * y * y + c[5] * x * y,
        "f_x": c[1] + 2 * c[3] * x + c[5] * y,
        "f_y": c[2] + 2 * c[4] * y + c[5] * x,
        "f_xx": 2 * c[3] * one,
        "f_yy": 2 * c[4] * one,
        "f_xy": c[5] * one,
    }


def worst_relative_error(points, h, kernel="revised_gaussian"):
    ops = shsph.Operators(points, h, kernel=kernel, laplacian="msph")
    worst = 0.0
    for c in COEFFS:
        exact = quadratic(c, points)
        got = ops.derivatives(exact["f"])
        assert got.columns == ["f", "f_x", "f_y", "f_xx", "f_yy", "f_xy"]
        assert got.height == len(points)
        for name, want in exact.items():
            err = np.max(np.abs(got[name].to_numpy() - want)) / max(1.0, np.max(np.abs(want)))
            worst = max(worst, err)
        lap = ops.laplacian(exact["f"])
        worst = max(worst, np.max(np.abs(lap - 2 * (c[3] + c[4]))) / max(1.0, abs(2 * (c[3] + c[4]))))
    return worst


CLOUDS = {
    "lattice": lambda: (jittered_lattice(24, 0.0)[0], 1.2 / 23),
    "jittered_30pct": lambda: (jittered_lattice(24, 0.3, seed=3)[0], 1.3 / 23),
    "random": lambda: (np.random.default_rng(5).uniform(0, 1, (900, 2)), 2.0 / 30),
    # a lattice cut by a straight free edge y >= 0.5: one-sided neighbourhoods there
    "free_boundary": lambda: (
        (lambda p: p[p[:, 1] >= 0.5 - 1e-12])(jittered_lattice(25, 0.0)[0]),
        1.3 / 24,
    ),
}


@pytest.mark.parametrize("kernel", ["revised_gaussian", "cubic_spline", "wendland_c2"])
@pytest.mark.parametrize("cloud", sorted(CLOUDS))
def test_quadratics_reproduced_to_round_off(cloud, kernel):
    points, h = CLOUDS[cloud]()
    assert worst_relative_error(points, h, kernel) < 1e-9


def test_metre_scale_cloud_matches_unit_scale():
    pts, dx = jittered_lattice(20, 0.3, seed=1)
    scale = 2.5e-3  # metres
    ops = shsph.Operators(pts * scale, 1.3 * dx * scale)
    assert ops.diagnostics["condition_number"].max() < 1e6
    c = COEFFS[0]
    exact = quadratic(c, pts)
    got = ops.derivatives(exact["f"])
    for name, power in [("f", 0), ("f_x", 1), ("f_y", 1), ("f_xx", 2), ("f_yy", 2), ("f_xy", 2)]:
        want = exact[name] / scale**power
        err = np.max(np.abs(got[name].to_numpy() - want)) / max(1.0 / scale**power, np.abs(want).max())
        assert err < 1e-9, name


def _errors(n_side):
    pts, dx = jittered_lattice(n_side, 0.3, seed=n_side)
    h = 1.3 * dx
    ops = shsph.Operators(pts, h, laplacian="msph")
    x, y = pts[:, 0], pts[:, 1]
    f = np.sin(x) * np.cos(y)
    d = ops.derivatives(f)
    lap = ops.laplacian(f)
    m = 3 * h
    inner = (x > m) & (y > m) & (x < 1 - m) & (y < 1 - m)
    eg = max(
        np.abs(d["f_x"].to_numpy() - np.cos(x) * np.cos(y))[inner].max(),
        np.abs(d["f_y"].to_numpy() + np.sin(x) * np.sin(y))[inner].max(),
    )
    el = np.abs(lap + 2 * f)[inner].max()
    return dx, eg, el


def test_observed_orders_on_jittered_clouds():
    # measured: gradient ~1.9-2.0, Laplacian ~0.7-1.2 (max norm, 30% jitter, h = 1.3 dx)
    (d1, _g1, l1), (d2, g2, l2), (d3, g3, l3) = (_errors(n) for n in (21, 41, 81))
    grad_order = np.log(g2 / g3) / np.log(d2 / d3)
    lap_order = np.log(l1 / l3) / np.log(d1 / d3)
    assert grad_order > 1.8
    assert lap_order > 0.6
    assert l3 < l2 < l1


def test_one_dimensional_shapes_and_columns():
    x = np.sort(np.random.default_rng(2).uniform(0, 1, 80))
    f = 1 - 2 * x + 3 * x * x
    for pts in (x, x[:, None]):
        ops = shsph.Operators(pts, 0.04, laplacian="msph")
        d = ops.derivatives(f)
        assert d.columns == ["f", "f_x", "f_xx"]
        np.testing.assert_allclose(d["f_x"], -2 + 6 * x, atol=1e-8)
        np.testing.assert_allclose(d["f_xx"], 6.0, atol=1e-7)
        np.testing.assert_allclose(ops.laplacian(f), 6.0, atol=1e-7)
    assert shsph.Operators(x, 0.04, order=1).derivatives(f).columns == ["f", "f_x"]


def test_order_one_columns_and_no_laplacian():
    pts, dx = jittered_lattice(12, 0.2)
    ops = shsph.Operators(pts, 1.2 * dx, order=1)
    f = 2 + 3 * pts[:, 0] - pts[:, 1]
    d = ops.derivatives(f)
    assert d.columns == ["f", "f_x", "f_y"]
    np.testing.assert_allclose(d["f_x"], 3.0, atol=1e-9)
    with pytest.raises(shsph.InputError, match="order"):
        shsph.Operators(pts, 1.2 * dx, order=1, laplacian="msph")
    # the default Laplacian needs no Hessian: exact for linear fields wherever
    # its moment conditions are feasible (not on the one-sided free edge)
    exact = ops._core.laplacian_residual() < 1e-6
    assert exact.sum() > 50
    np.testing.assert_allclose(ops.laplacian(f)[exact], 0.0, atol=1e-5)


def test_three_dimensional_columns():
    g = np.arange(6, dtype=float)
    pts = np.array(np.meshgrid(g, g, g)).reshape(3, -1).T * 0.1
    ops = shsph.Operators(pts, 0.14, laplacian="msph")
    f = pts[:, 0] ** 2 + pts[:, 1] * pts[:, 2]
    d = ops.derivatives(f)
    assert d.columns == ["f", "f_x", "f_y", "f_z", "f_xx", "f_yy", "f_zz", "f_xy", "f_xz", "f_yz"]
    np.testing.assert_allclose(d["f_yz"], 1.0, atol=1e-8)
    np.testing.assert_allclose(ops.laplacian(f), 2.0, atol=1e-8)


def test_axisymmetric_laplacian_with_axis_particles():
    pts, dx = jittered_lattice(16, 0.0)
    r, z = pts[:, 0], pts[:, 1]
    assert (r == 0).sum() == 16
    ops = shsph.Operators(pts, 1.2 * dx, geometry="axisymmetric", laplacian="msph")
    f = 0.5 - z + 2.0 * r**2 + 0.75 * z**2  # lap = 4 * 2 + 2 * 0.75
    np.testing.assert_allclose(ops.laplacian(f), 9.5, rtol=1e-8)
    planar = shsph.Operators(pts, 1.2 * dx, laplacian="msph").laplacian(f)
    np.testing.assert_allclose(planar, 4.0 + 1.5, rtol=1e-8)


def test_diagnostics_frame():
    pts, dx = jittered_lattice(10, 0.3)
    ops = shsph.Operators(pts, 1.3 * dx)
    diag = ops.diagnostics
    assert diag.columns == ["particle", "neighbours", "condition_number", "order_used", "laplacian_residual"]
    assert diag.height == 100
    assert diag["particle"].to_list() == list(range(100))
    assert diag["neighbours"].min() >= 6
    assert (diag["order_used"] == 2).all()
    assert diag["condition_number"].is_finite().all()


def test_given_volumes_are_used():
    pts, dx = jittered_lattice(15, 0.0)
    est = shsph.Operators(pts, 1.2 * dx)
    given = shsph.Operators(pts, 1.2 * dx, volumes=np.full(225, dx * dx), laplacian="msph")
    np.testing.assert_array_equal(given.volumes, dx * dx)
    # interior estimates are close to dx^2 on a lattice
    assert abs(est.volumes[7 * 15 + 7] / dx**2 - 1) < 0.01
    f = pts[:, 0] ** 2
    np.testing.assert_allclose(given.laplacian(f), 2.0, rtol=1e-9)


def test_fallback_records_order_used():
    line = np.column_stack([np.linspace(0, 1, 20), np.zeros(20)])
    with pytest.raises(shsph.IllConditionedError) as info:
        shsph.Operators(line, 0.08)
    err = info.value
    assert err.particle == 0
    assert err.neighbours >= 1
    assert err.condition_number == float("inf")
    assert "particle 0" in str(err)
    ops = shsph.Operators(line, 0.08, on_ill_conditioned="fallback")
    assert set(ops.diagnostics["order_used"].to_list()) == {0}
    np.testing.assert_allclose(ops.derivatives(np.full(20, 2.5))["f"], 2.5)


def test_identical_for_one_and_two_threads():
    pts, dx = jittered_lattice(80, 0.3, seed=9)
    f = np.sin(7 * pts[:, 0]) * pts[:, 1]
    a = shsph.Operators(pts, 1.3 * dx, threads=1)
    b = shsph.Operators(pts, 1.3 * dx, threads=2)
    np.testing.assert_array_equal(a.laplacian(f), b.laplacian(f))
    pl.testing.assert_frame_equal(a.derivatives(f), b.derivatives(f))


def test_core_build_copies_strided_and_large_point_arrays_exactly():
    """The binding's own copy of the points (which the cloud then keeps, no
    second copy): a strided array, copied element by element, and one past
    the parallel copy's threshold (2^20 values, copied in parts on two
    threads) build the operator of a plain copy built on one thread."""
    from shsph import _core
    from shsph.bench import lattice

    flat, dx = lattice(730)  # 532,900 points: 1,065,800 coordinates
    assert flat.size > 2**20
    h = np.array([1.2 * dx])

    def build(points: np.ndarray, threads: int) -> _core.Operators:
        return _core.Operators(points, 2, h, derivatives=False, threads=threads, laplacian_form="msph")

    want = build(flat.copy(), 1).laplacian_csr()
    spaced = np.zeros(2 * flat.size)
    spaced[::2] = flat
    strided = spaced[::2]
    assert not strided.flags.c_contiguous
    for points in (flat, strided):
        got = build(points, 2).laplacian_csr()
        for a, b in zip(want, got, strict=True):
            np.testing.assert_array_equal(a, b)


def test_gil_released_during_build():
    pts, dx = jittered_lattice(700, 0.3)
    ticks = 0
    done = threading.Event()

    def build():
        shsph.Operators(pts, 1.3 * dx, laplacian="msph")
        done.set()

    t = threading.Thread(target=build)
    t0 = time.perf_counter()
    t.start()
    while not done.is_set():
        ticks += 1
        time.sleep(0.001)
    t.join()
    elapsed = time.perf_counter() - t0
    # the main thread kept running while Rust worked: roughly one tick per ms
    assert elapsed > 0.05
    assert ticks > 0.3 * elapsed / 0.001


def test_numpy_baseline_is_the_same_operator():
    """The benchmarks' NumPy/SciPy baseline computes the same MSPH Laplacian."""
    from shsph import baseline

    pts, dx = jittered_lattice(30, 0.0)
    lap = baseline.msph_laplacian(pts, 1.2 * dx)
    ops = shsph.Operators(pts, 1.2 * dx, laplacian="msph")
    f = np.sin(3 * pts[:, 0]) * np.cos(2 * pts[:, 1])
    ours = ops.laplacian(f)
    np.testing.assert_allclose(lap @ f, ours, rtol=0, atol=1e-9 * np.abs(ours).max())
