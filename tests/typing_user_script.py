"""A user's script, as a user would write it: checked by ``mypy --strict`` in
tests/test_typing.py (every public name it touches must be typed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import polars as pl
import shsph
from shsph.heat import HeatProblem


def laplacian_error(n: int) -> float:
    pts: npt.NDArray[np.float64] = np.random.default_rng(0).uniform(0, 1, (n, 2))
    ops = shsph.Operators(pts, h=2.0 / np.sqrt(n), on_ill_conditioned="fallback", threads=2)
    f = pts[:, 0] ** 2 + pts[:, 1] ** 2
    lap: npt.NDArray[np.float64] = ops.laplacian(f)
    d: pl.DataFrame = ops.derivatives(f)
    assert "f_x" in d.columns
    return float(np.abs(lap - 4.0).max())


def study(out: Path) -> pl.DataFrame:
    scene: shsph.Scene = shsph.cases.centrifugal_thermite(sizes=["dp1"], t_end=0.01)
    try:
        res: shsph.Result = shsph.run(
            scene, progress=False, checkpoint=out / "ck.npz", checkpoint_every=1000, resume=True, threads=1
        )
    except shsph.InputError as exc:
        print(f"bad input in {exc.field}: {exc}")
        raise
    except shsph.ShsphError:
        raise
    written: list[Path] = res.write(out, figures=False)
    assert written
    partial: bool = res.partial
    steps: int = res.diagnostics["steps"]
    print(partial, steps, shsph.__version__)
    return res.summary.filter(pl.col("material") == "iron")


def heat() -> float:
    x = np.linspace(0.0, 1.0, 41)
    problem = HeatProblem(points=x, h=1.2 / 40, rho=1.0, heat_capacity=1.0, conductivity=1.0, initial=1.0)
    t, steps, dt = problem.solve(0.01)
    return float(t.mean()) + steps * dt


if __name__ == "__main__":
    print(laplacian_error(500), heat())
