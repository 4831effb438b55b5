"""Scenes from TOML files (``shsph run CASE.toml``). The schema is in README.md.

Every error is a :class:`shsph.InputError` naming the key and its line.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Collection
from pathlib import Path
from typing import Any

import numpy as np

from shsph import cases
from shsph.errors import InputError
from shsph.scene import PrescribedTemperature, Scene

__all__ = ["load_scene", "scene_from_toml"]

CASES = ("centrifugal_thermite",)
OVERRIDES = {
    "sizes", "viscosity", "g_level", "spin_radius", "rpm", "dt", "t_end", "output_interval",
    "integrator", "peak_temperature", "pellet_thickness", "kernel", "gravity",
}  # fmt: skip


def _line(text: str, key: str | None) -> str:
    if key is None:
        return "line ?"
    for n, line in enumerate(text.splitlines(), start=1):
        if re.match(rf"\s*{re.escape(key)}\s*=", line) or re.match(rf"\s*\[\s*{re.escape(key)}\s*\]", line):
            return f"line {n}"
    return "line ?"


def scene_from_toml(
    text: str, source: str = "<string>", base_dir: Path | None = None, *, ignore: Collection[str] = ()
) -> Scene:
    """Parse a TOML document into a validated :class:`Scene`.

    ``ignore``: top-level keys that belong to someone else (``shsph sweep``'s
    ``grid`` table) and are skipped.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{source}: malformed TOML: {exc}", source) from exc
    for key in ignore:
        doc.pop(key, None)
    case = doc.pop("case", "centrifugal_thermite")
    if case not in CASES:
        raise InputError(
            f"case: unknown case {case!r} ({source} {_line(text, 'case')}); expected one of {CASES}",
            "case",
        )
    temperature = doc.pop("temperature", None)
    for key in doc:
        if key not in OVERRIDES:
            raise InputError(
                f"{key}: unknown key ({source} {_line(text, key)}); expected one of {sorted(OVERRIDES)}",
                key,
            )
    overrides: dict[str, Any] = dict(doc)
    if temperature is not None:
        overrides["temperature"] = _temperature(temperature, text, source, base_dir)
    try:
        scene = cases.centrifugal_thermite(**overrides)
        scene.validate()
    except InputError as exc:
        toml_key = _toml_key(exc.field, doc)
        where = f" ({source} {_line(text, toml_key)})" if toml_key else f" ({source})"
        raise InputError(f"{exc}{where}", exc.field) from exc
    except TypeError as exc:
        raise InputError(f"{source}: a value has the wrong type ({exc})", source) from exc
    return scene


# scene fields that come from a differently named TOML key
ALIASES = {
    "spin.g_level": "g_level", "spin.radius": "spin_radius", "spin.rpm": "rpm",
    "spin": "g_level", "pellet.r_inner": "pellet_thickness", "pellet.r_outer": "pellet_thickness",
}  # fmt: skip


def _toml_key(field: str, doc: dict[str, Any]) -> str | None:
    """The TOML key a scene field came from, if the document set it."""
    if field in ALIASES and ALIASES[field] in doc:
        return ALIASES[field]
    if field == "spin" and "rpm" in doc:
        return "rpm"
    root = field.split(".")[0].split("[")[0]
    if root in doc or root == "temperature":
        return root
    return None


def _temperature(table: Any, text: str, source: str, base_dir: Path | None) -> PrescribedTemperature:
    where = f"({source} {_line(text, 'temperature')})"
    if not isinstance(table, dict):
        raise InputError(f"temperature: expected a table {where}", "temperature")
    unknown = sorted(set(table) - {"csv", "time", "temperature"})
    if unknown:
        raise InputError(f"temperature.{unknown[0]}: unknown key {where}", f"temperature.{unknown[0]}")
    if "csv" in table:
        if not isinstance(table["csv"], str) or not table["csv"]:
            raise InputError(
                f"temperature.csv: expected a file name (a non-empty string), got {table['csv']!r} "
                f"({source} {_line(text, 'csv')})",
                "temperature.csv",
            )
        path = Path(table["csv"])
        if base_dir is not None and not path.is_absolute():
            path = base_dir / path
        return PrescribedTemperature.from_csv(path)
    if "time" not in table or "temperature" not in table:
        raise InputError(
            f'temperature: give csv = "file.csv", or both time and temperature arrays {where}',
            "temperature",
        )
    try:
        t = np.asarray(table["time"], dtype=np.float64)
        v = np.asarray(table["temperature"], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"temperature: arrays must hold numbers {where}", "temperature") from exc
    return PrescribedTemperature(t, v, note=f"from {source}")


def load_scene(path: str | Path) -> Scene:
    """Read a scene from a TOML file."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc})", str(p)) from exc
    return scene_from_toml(text, source=p.name, base_dir=p.parent)
