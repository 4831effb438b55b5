"""shsph: Modified Smoothed Particle Hydrodynamics for centrifugal combustion synthesis.

The numerics live in a Rust core (``shsph._core``); this package builds cases
and returns results as Polars frames.
"""

from __future__ import annotations

from shsph import cases, materials
from shsph._core import __version__
from shsph.errors import (
    IllConditionedError,
    InputError,
    NumericalError,
    ShsphError,
    UnstableOperatorError,
)
from shsph.materials import Material, ViscosityLaw
from shsph.operators import Operators
from shsph.run import Result, run
from shsph.scene import Particle, Pellet, PrescribedTemperature, Scene, Spin
from shsph.sweep import sweep

__all__ = [
    "IllConditionedError",
    "InputError",
    "Material",
    "NumericalError",
    "Operators",
    "Particle",
    "Pellet",
    "PrescribedTemperature",
    "Result",
    "Scene",
    "ShsphError",
    "Spin",
    "UnstableOperatorError",
    "ViscosityLaw",
    "__version__",
    "cases",
    "materials",
    "run",
    "sweep",
]
