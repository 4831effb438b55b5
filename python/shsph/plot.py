"""Figures of a run (needs the ``plot`` extra: matplotlib).

Each function takes a history frame (``Result.history``) and an optional
Axes, and returns the Axes. :func:`write_figures` writes the five paper
figures as PNG. :func:`sweep` draws a parameter study (``shsph.sweep``'s frame).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import polars as pl

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from shsph.run import Result

__all__ = [
    "displacement",
    "sweep",
    "velocity",
    "velocity_gradient",
    "viscosity",
    "write_figures",
]

STYLE = {"dp1": "-", "dp2": "--", "dp3": ":"}


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - exercised without the extra
        raise ImportError("figures need matplotlib: pip install 'shsph[plot]'") from exc
    return plt


def _axes(ax: Axes | None) -> Axes:
    if ax is not None:
        return ax
    _, new = _pyplot().subplots(figsize=(6.4, 4.2), layout="constrained")
    return new  # type: ignore[no-any-return]


def _mean_by_time(history: pl.DataFrame, material: str, code: str, col: str) -> pl.DataFrame:
    return (
        history.filter((pl.col("material") == material) & (pl.col("size_code") == code))
        .group_by("time")
        .agg(pl.col(col).mean())
        .sort("time")
    )


def _groups(history: pl.DataFrame, material: str | None = None) -> list[tuple[str, str]]:
    moving = history.filter(pl.col("viscosity").is_not_null())
    if material is not None:
        moving = moving.filter(pl.col("material") == material)
    pairs = moving.select("material", "size_code").unique().sort("material", "size_code")
    return [(m, c) for m, c in pairs.iter_rows()]


def viscosity(history: pl.DataFrame, ax: Axes | None = None) -> Axes:
    """Melt viscosity against time per material (paper Fig. 2)."""
    ax = _axes(ax)
    for material in sorted({m for m, _ in _groups(history)}):
        d = (
            history.filter((pl.col("material") == material) & pl.col("viscosity").is_not_null())
            .group_by("time")
            .agg(pl.col("viscosity").first())
            .sort("time")
        )
        ax.semilogy(d["time"], d["viscosity"], label=material)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("viscosity (Pa s)")
    ax.set_title("Melt viscosity")
    ax.legend()
    return ax


def velocity(history: pl.DataFrame, material: str, ax: Axes | None = None) -> Axes:
    """Radial velocity, MSPH (lines) against equation (7) (markers), per size (Figs. 3-4)."""
    ax = _axes(ax)
    for _, code in _groups(history, material):
        msph = _mean_by_time(history, material, code, "velocity")
        exact = _mean_by_time(history, material, code, "velocity_exact")
        (line,) = ax.plot(msph["time"], msph["velocity"], STYLE.get(code, "-"), label=f"{code} MSPH")
        step = max(1, exact.height // 40)
        ax.plot(
            exact["time"][::step], exact["velocity_exact"][::step], "o", ms=3,
            color=line.get_color(), label=f"{code} exact (7)",
        )  # fmt: skip
    ax.set_xscale("symlog", linthresh=1e-3)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("radial velocity (m/s)")
    ax.set_title(f"{material}: radial velocity")
    ax.legend(fontsize="small")
    return ax


def _per_group(
    history: pl.DataFrame, col: str, scale: float, ylabel: str, title: str, ax: Axes | None
) -> Axes:
    """One line per (material, size) of the group mean of ``col`` (times ``scale``)."""
    ax = _axes(ax)
    for material, code in _groups(history):
        d = _mean_by_time(history, material, code, col)
        ax.plot(d["time"], scale * d[col], STYLE.get(code, "-"), label=f"{material} {code}")
    ax.set_xscale("symlog", linthresh=1e-3)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize="small")
    return ax


def velocity_gradient(history: pl.DataFrame, ax: Axes | None = None) -> Axes:
    """MSPH radial velocity gradient dV/dr against time (Fig. 5)."""
    return _per_group(history, "velocity_gradient", 1.0, "dV/dr (1/s)", "Radial velocity gradient (MSPH)", ax)


def displacement(history: pl.DataFrame, ax: Axes | None = None) -> Axes:
    """Radial displacement r - r0 (mm) against time (Fig. 6)."""
    return _per_group(history, "displacement", 1e3, "radial displacement (mm)", "Radial displacement", ax)


def write_figures(result: Result, directory: Path) -> list[str]:
    """Write the five figures as PNG into ``directory``; returns the file names."""
    plt = _pyplot()
    h = result.history
    figures: dict[str, Any] = {
        "viscosity.png": lambda ax: viscosity(h, ax),
        "velocity_iron.png": lambda ax: velocity(h, "iron", ax),
        "velocity_alumina.png": lambda ax: velocity(h, "alumina", ax),
        "velocity_gradient.png": lambda ax: velocity_gradient(h, ax),
        "displacement.png": lambda ax: displacement(h, ax),
    }
    for name, draw in figures.items():
        fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
        draw(ax)
        fig.savefig(directory / name, dpi=110)
        plt.close(fig)
    return list(figures)


MARKERS = {"iron": "o", "alumina": "s"}
LINES = {"iron": "-", "alumina": "--"}


def _label(value: object) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def sweep(frame: pl.DataFrame, path: str | Path | None = None) -> Figure:
    """A parameter study (the frame of :func:`shsph.sweep`): infiltration depth
    and arrest time against particle diameter, one line per material and per
    combination of the other swept fields (temperature, spin, ...); colour is
    the combination, marker and dash the material. Failed and unfinished runs
    are left out. Writes a PNG to ``path`` if given; returns the Figure.
    """
    from shsph.sweep import tidy

    plt = _pyplot()
    long = tidy(frame.filter(pl.col("status") == "ok"))
    head = frame.columns[: frame.columns.index("status")]
    # the swept fields that label a line (size and material are on the axes and markers)
    others = [c for c in head if c not in ("run", "param_diameter", "param_size_code", "param_material")]
    lines = long.select(*others, "material").unique().sort(pl.all()).rows(named=True) if long.height else []
    combos = sorted({tuple(line[c] for c in others) for line in lines})
    cmap = plt.get_cmap("viridis" if len(combos) > 10 else "tab10")
    fig, (left, right) = plt.subplots(1, 2, figsize=(11.0, 4.2), layout="constrained")
    for line in lines:
        d = (
            long.filter(*[pl.col(c) == v for c, v in line.items()])
            .group_by("diameter")
            .agg(pl.col("infiltration_depth", "arrest_time").mean())
            .sort("diameter")
        )
        n = combos.index(tuple(line[c] for c in others))
        material = str(line["material"])
        style = {
            "marker": MARKERS.get(material, "^"),
            "linestyle": LINES.get(material, ":"),
            "color": cmap(n / max(1, len(combos) - 1)) if len(combos) > 10 else cmap(n),
            "label": ", ".join(
                [material, *(f"{c.removeprefix('param_')} = {_label(line[c])}" for c in others)]
            ),
        }
        left.plot(1e6 * d["diameter"], 1e3 * d["infiltration_depth"], **style)
        right.plot(1e6 * d["diameter"], d["arrest_time"], **style)
    for ax, what in ((left, "infiltration depth (mm)"), (right, "arrest time (s)")):
        ax.set_xlabel("particle diameter (um)")
        ax.set_ylabel(what)
        ax.set_title(f"{what.split(' (')[0].capitalize()} against particle size")
    if 0 < len(lines) <= 16:
        right.legend(fontsize="x-small", loc="best")
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig  # type: ignore[no-any-return]
