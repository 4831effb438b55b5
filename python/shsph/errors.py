"""Exceptions raised by shsph. Every error is a :class:`ShsphError`.

The compiled core maps each variant of its one error enum to one class here.
"""

from __future__ import annotations

__all__ = ["IllConditionedError", "InputError", "NumericalError", "ShsphError", "UnstableOperatorError"]


class ShsphError(Exception):
    """Base class of every error shsph raises."""


class InputError(ShsphError, ValueError):
    """Bad input: a shape, a non-finite or out-of-range value, an unknown name.

    ``field`` names the offending argument (with an index where one applies).
    """

    def __init__(self, message: str, field: str = "") -> None:
        super().__init__(message)
        self.field = field


class IllConditionedError(ShsphError):
    """A particle's MSPH moment matrix is singular, short of neighbours, or too
    badly conditioned for the requested order.

    Attributes
    ----------
    particle : int
        Index of the first such particle.
    neighbours : int
        Its neighbour count, itself included.
    condition_number : float
        Dimensionless 1-norm condition number of its moment matrix (inf if singular).
    order : int
        The order that was requested.
    """

    def __init__(
        self,
        message: str,
        particle: int = -1,
        neighbours: int = 0,
        condition_number: float = float("inf"),
        order: int = 2,
    ) -> None:
        super().__init__(message)
        self.particle = particle
        self.neighbours = neighbours
        self.condition_number = condition_number
        self.order = order


class NumericalError(ShsphError, ArithmeticError):
    """A non-finite value (or a non-physical one, a temperature <= 0 K)
    appeared during a run: ``step``, ``time`` (s), ``particle`` and ``field``
    say where."""

    def __init__(
        self,
        message: str,
        step: int = -1,
        time: float = float("nan"),
        particle: int = -1,
        field: str = "",
    ) -> None:
        super().__init__(message)
        self.step = step
        self.time = time
        self.particle = particle
        self.field = field


class UnstableOperatorError(ShsphError):
    """An operator has a growing mode (an eigenvalue with positive real part):
    explicit and Crank-Nicolson steps would blow up at any dt.

    Attributes: ``h_over_dx`` (smoothing length over the mean spacing),
    ``growth_rate`` (the rightmost eigenvalue, 1/s), ``particles`` (where the
    mode is largest).
    """

    def __init__(
        self,
        message: str,
        h_over_dx: float = float("nan"),
        growth_rate: float = float("nan"),
        particles: list[int] | None = None,
    ) -> None:
        super().__init__(message)
        self.h_over_dx = h_over_dx
        self.growth_rate = growth_rate
        self.particles = particles or []
