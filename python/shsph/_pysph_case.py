# mypy: ignore-errors
"""The planar sin-sin heat problem in PySPH (run as a script by a PySPH interpreter).

Not part of the shsph package proper: :mod:`shsph.peers` runs it in a
subprocess with the interpreter that has PySPH (``pip install pysph``), one
process per (resolution, threads) with ``OMP_NUM_THREADS`` set, and reads
the one line of JSON it prints after ``SHSPH_PYSPH_RESULT``. It must not
import shsph (PySPH's interpreter need not have it).

The problem is shsph's ``validation.sin_sin``: the lattice
``shsph.heat.lattice(0, 1, 0, 1, 1/n)`` (same points, rebuilt here with the
same numpy calls), h = 1.2 dx, rho = c = k = 1, T = 1 + sin(pi x) sin(pi y)
exp(-2 pi^2 t), the particles within dx/2 of the boundary held at T = 1
(a second particle array that is a source but is not integrated), forward
Euler to t_end, L2 error sqrt(mean(err^2)) over the free particles.

The operator is the standard SPH conduction Laplacian (Brookshaw 1985,
Cleary & Monaghan 1999), written as a PySPH Equation:

    dT_i/dt = sum_j (m_j / rho_j) 4 k_i k_j / (k_i + k_j) (T_i - T_j)
              (x_ij . grad_i W_ij) / (rho_i c_i (|x_ij|^2 + eta h_ij^2)),  eta = 0.01

with m_j = rho dx^2 and PySPH's CubicSpline (support 2h, as shsph's kernels)
unless ``--kernel`` says otherwise. The time step is ``dt_factor`` (0.9) of
the forward-Euler stable step 1 / max_i |C_ii|, where C_ii = -sum_j of the
pair coefficients is largest at an interior particle of the lattice (fewer
neighbours near the boundary) and is computed here with PySPH's own kernel;
then dt = t_end / ceil(t_end / dt) so the run ends at t_end exactly.

The particles never move, so by default the integrator evaluates the
accelerations without rebuilding the neighbour search each step and the
linked-list NNPS caches its neighbour lists (``--update-nnps`` and
``--no-cache`` give PySPH's generic EulerIntegrator path). OpenMP is on when
threads > 1 (``get_config().use_openmp``), off for the serial runs.
Only the stepping is timed (wall_time); code generation, the Cython compile
(or loading the cached module), building the arrays and the neighbour search
are compile_time.
"""

import argparse
import json
import math
import os
import sys
import time
import traceback

import numpy as np

MARKER = "SHSPH_PYSPH_RESULT "

try:  # PySPH's code generation reads these classes' source: they must sit at module level
    from pysph.sph.equation import Equation
    from pysph.sph.integrator import EulerIntegrator
    from pysph.sph.integrator_step import IntegratorStep

    _MISSING = None
except ImportError as e:  # reported as the run's status by main()
    _MISSING = e
    Equation = IntegratorStep = EulerIntegrator = object


class BrookshawConduction(Equation):
    """dT_i/dt, Brookshaw / Cleary-Monaghan (see the module docstring)."""

    def __init__(self, dest, sources, eta=0.01):
        self.eta = eta
        super().__init__(dest, sources)

    def initialize(self, d_idx, d_aT):
        d_aT[d_idx] = 0.0

    def loop(self, d_idx, s_idx, d_T, s_T, d_rho, s_rho, s_m, d_k, s_k, d_c, d_aT, XIJ, R2IJ, HIJ, DWIJ):
        rdw = XIJ[0] * DWIJ[0] + XIJ[1] * DWIJ[1] + XIJ[2] * DWIJ[2]
        kij = 4.0 * d_k[d_idx] * s_k[s_idx] / (d_k[d_idx] + s_k[s_idx])
        vj = s_m[s_idx] / s_rho[s_idx]
        den = d_rho[d_idx] * d_c[d_idx] * (R2IJ + self.eta * HIJ * HIJ)
        d_aT[d_idx] += vj * kij * (d_T[d_idx] - s_T[s_idx]) * rdw / den


class ConductionEulerStep(IntegratorStep):
    def stage1(self, d_idx, d_T, d_aT, dt):
        d_T[d_idx] += dt * d_aT[d_idx]


class StaticEulerIntegrator(EulerIntegrator):
    """Forward Euler for particles that never move: no NNPS rebuild per step."""

    def one_timestep(self, t, dt):
        self.compute_accelerations(0, False)
        self.stage1()
        self.do_post_stage(dt, 1)


def lattice(x0, x1, y0, y1, spacing):
    """shsph.heat.lattice, verbatim."""
    nx = round((x1 - x0) / spacing) + 1
    ny = round((y1 - y0) / spacing) + 1
    x, y = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny))
    return np.column_stack([x.ravel(), y.ravel()])


def _kernel(name):
    from pysph.base import kernels

    classes = {
        "cubic": kernels.CubicSpline,
        "quintic": kernels.QuinticSpline,
        "gaussian": kernels.Gaussian,
        "wendland": kernels.WendlandQuintic,
    }
    return classes[name](dim=2)


def _interior_diagonal(kernel, dx, h, eta):
    """|C_ii| of an interior lattice particle (rho = c = k = 1, m = dx^2)."""
    reach = math.ceil(kernel.radius_scale * h / dx) + 1
    grad = [0.0, 0.0, 0.0]
    total = 0.0
    for a in range(-reach, reach + 1):
        for b in range(-reach, reach + 1):
            if a == 0 and b == 0:
                continue
            xij = [-a * dx, -b * dx, 0.0]
            r2 = xij[0] ** 2 + xij[1] ** 2
            kernel.gradient(xij, math.sqrt(r2), h, grad)
            rdw = xij[0] * grad[0] + xij[1] * grad[1]
            total += dx * dx * 2.0 * rdw / (r2 + eta * h * h)
    return -total


def run(resolution, threads, t_end, h_ratio, kernel_name, dt_factor, update_nnps, cache, eta):
    t_setup = time.perf_counter()
    if _MISSING is not None:
        raise _MISSING
    from compyle.config import get_config
    from pysph.base.nnps import LinkedListNNPS
    from pysph.base.utils import get_particle_array
    from pysph.sph.acceleration_eval import AccelerationEval
    from pysph.sph.equation import Group
    from pysph.sph.sph_compiler import SPHCompiler

    get_config().use_openmp = threads > 1

    dx = 1.0 / resolution
    h = h_ratio * dx
    pts = lattice(0.0, 1.0, 0.0, 1.0, dx)
    x, y = pts[:, 0], pts[:, 1]
    edge = 0.5 * dx
    fixed = (x < edge) | (x > 1 - edge) | (y < edge) | (y > 1 - edge)
    shape = np.sin(np.pi * x) * np.sin(np.pi * y)
    initial = np.where(fixed, 0.0, shape) + 1.0

    def array(name, mask):
        k = int(mask.sum())
        one = np.ones(k)
        return get_particle_array(
            name=name, x=x[mask], y=y[mask], h=h * one, m=dx * dx * one, rho=one.copy(),
            c=one.copy(), k=one.copy(), T=initial[mask].copy(), aT=np.zeros(k),
        )  # fmt: skip

    free = array("free", ~fixed)
    wall = array("wall", fixed)
    kernel = _kernel(kernel_name)
    equations = [Group(equations=[BrookshawConduction(dest="free", sources=["free", "wall"], eta=eta)])]
    a_eval = AccelerationEval([free, wall], equations, kernel, mode="serial", backend="cython")
    integ_cls = EulerIntegrator if update_nnps else StaticEulerIntegrator
    integrator = integ_cls(free=ConductionEulerStep())
    compiler = SPHCompiler(a_eval, integrator)
    compiler.compile()
    nnps = LinkedListNNPS(dim=2, particles=[free, wall], radius_scale=kernel.radius_scale, cache=cache)
    a_eval.set_nnps(nnps)
    integrator.set_nnps(nnps)
    nnps.update()

    stable = 1.0 / _interior_diagonal(kernel, dx, h, eta)
    steps = max(1, math.ceil(t_end / (dt_factor * stable)))
    dt = t_end / steps
    compile_time = time.perf_counter() - t_setup

    t = 0.0
    t0 = time.perf_counter()
    for _ in range(steps):
        integrator.step(t, dt)
        t += dt
    wall_time = time.perf_counter() - t0

    T = free.get("T")
    xf, yf = free.get("x"), free.get("y")
    exact = 1.0 + np.sin(np.pi * xf) * np.sin(np.pi * yf) * math.exp(-2.0 * np.pi**2 * t_end)
    err = T - exact
    n_free = int(free.get_number_of_particles())
    n_all = n_free + int(wall.get_number_of_particles())
    import pysph

    return {
        "code": "pysph", "resolution": resolution, "n": n_all, "n_free": n_free, "threads": threads,
        "dt": dt, "dt_stable": stable, "steps": steps, "wall_time": wall_time,
        "compile_time": compile_time, "error_l2": float(np.sqrt(np.mean(err**2))),
        "error_max": float(np.abs(err).max()), "updates_per_s": n_free * steps / wall_time,
        "kernel": kernel_name, "openmp": bool(get_config().use_openmp),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS", ""),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", ""), "update_nnps": update_nnps,
        "cache": cache, "pysph_version": getattr(pysph, "__version__", "?"), "status": "ok",
    }  # fmt: skip


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resolution", type=int, required=True)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--t-end", type=float, default=0.05)
    p.add_argument("--h-ratio", type=float, default=1.2)
    p.add_argument("--kernel", choices=("cubic", "quintic", "gaussian", "wendland"), default="cubic")
    p.add_argument("--dt-factor", type=float, default=0.9)
    p.add_argument("--eta", type=float, default=0.01)
    p.add_argument("--update-nnps", action="store_true", help="rebuild the neighbour search every step")
    p.add_argument("--no-cache", action="store_true", help="no neighbour-list cache in the NNPS")
    a = p.parse_args(argv)
    try:
        out = run(a.resolution, a.threads, a.t_end, a.h_ratio, a.kernel, a.dt_factor, a.update_nnps,
                  not a.no_cache, a.eta)  # fmt: skip
    except Exception as e:
        traceback.print_exc()
        out = {"code": "pysph", "resolution": a.resolution, "threads": a.threads,
               "status": f"error: {type(e).__name__}: {e}"}  # fmt: skip
    sys.stdout.write(MARKER + json.dumps(out) + "\n")
    sys.stdout.flush()
    return 0 if out["status"] == "ok" else 1


if __name__ == "__main__":
    sys.exit(main())
