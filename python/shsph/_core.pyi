# Stub of the compiled module shsph._core (rust/src/python). Keep in step with it.
from typing import Any, final

import numpy as np
import numpy.typing as npt

__all__ = ["HeatSolver", "Operators", "Simulation", "__version__", "stream_sum"]

__version__: str

def stream_sum(data: npt.NDArray[np.float64], threads: int | None = None) -> float: ...

@final
class Operators:
    def __new__(
        cls,
        points: npt.NDArray[np.float64],
        dim: int,
        h: npt.NDArray[np.float64],
        volumes: npt.NDArray[np.float64] | None = None,
        kernel: str = "revised_gaussian",
        order: int = 2,
        geometry: str = "planar",
        on_ill_conditioned: str = "error",
        max_condition: float = 1e8,
        threads: int | None = None,
        derivatives: bool = True,
        laplacian: bool | None = None,
        laplacian_form: str = "default",
    ) -> Operators: ...
    def __len__(self) -> int: ...
    @property
    def dim(self) -> int: ...
    @property
    def nnz(self) -> int: ...
    @property
    def derivative_names(self) -> list[str]: ...
    @property
    def memory_bytes(self) -> int: ...
    @property
    def volumes(self) -> npt.NDArray[np.float64]: ...
    def derivatives(self, values: npt.NDArray[np.float64]) -> list[npt.NDArray[np.float64]]: ...
    def laplacian(self, values: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]: ...
    def laplacian_repeat(self, values: npt.NDArray[np.float64], repeats: int) -> npt.NDArray[np.float64]: ...
    def diagnostics(self) -> dict[str, npt.NDArray[np.generic]]: ...
    def stability(self, fixed: list[bool] | None = None) -> dict[str, Any]: ...
    def laplacian_residual(self) -> npt.NDArray[np.float64]: ...
    def laplacian_csr(
        self,
    ) -> tuple[npt.NDArray[np.uint64], npt.NDArray[np.uint32], npt.NDArray[np.float64]]: ...

@final
class Simulation:
    def __new__(
        cls,
        r: npt.NDArray[np.float64],
        z: npt.NDArray[np.float64],
        diameter: npt.NDArray[np.float64],
        h: npt.NDArray[np.float64],
        material: list[int],
        group: list[int],
        rho_particle: list[float],
        rho_melt: list[float],
        solidus: list[float],
        law_form: list[str],
        law_eta: list[float],
        law_t_ref: list[float],
        law_activation: list[float],
        omega: float,
        gravity: float,
        r_stop: float,
        dt: float,
        steps: int,
        output_every: int,
        integrator: str,
        history_time: npt.NDArray[np.float64],
        history_temperature: npt.NDArray[np.float64],
        kernel: str = "revised_gaussian",
        rebuild_fraction: float = 0.05,
        heat: HeatSolver | None = None,
        heat_every: int = 1,
        threads: int | None = None,
    ) -> Simulation: ...
    def advance(self, steps: int) -> bool: ...
    def get_state(self) -> dict[str, Any]: ...
    def set_state(self, state: dict[str, Any]) -> None: ...
    @property
    def step(self) -> int: ...
    @property
    def steps(self) -> int: ...
    def columns(self) -> dict[str, npt.NDArray[np.generic]]: ...
    def diagnostics(self) -> dict[str, Any]: ...
    def heat_state(self) -> dict[str, Any] | None: ...

@final
class HeatSolver:
    def __new__(
        cls,
        points: npt.NDArray[np.float64],
        dim: int,
        h: npt.NDArray[np.float64],
        rho: npt.NDArray[np.float64],
        heat_capacity: npt.NDArray[np.float64],
        conductivity: npt.NDArray[np.float64],
        initial: npt.NDArray[np.float64],
        conversion: npt.NDArray[np.float64],
        geometry: str = "planar",
        kernel: str = "revised_gaussian",
        laplacian: str = "default",
        reaction: tuple[float, float, float, float] | None = None,
        fixed: npt.NDArray[np.bool_] | list[bool] | None = None,
        area_per_volume: npt.NDArray[np.float64] | None = None,
        h_conv: npt.NDArray[np.float64] | None = None,
        emissivity: npt.NDArray[np.float64] | None = None,
        ambient: float = 300.0,
    ) -> HeatSolver: ...
    def advance(
        self,
        steps: int,
        dt: float,
        integrator: str = "forward_euler",
        subcycle: bool = False,
        threads: int | None = None,
    ) -> int: ...
    def substeps(self, dt: float, integrator: str = "forward_euler", subcycle: bool = False) -> int: ...
    def stability(self) -> dict[str, Any]: ...
    def temperature(self) -> npt.NDArray[np.float64]: ...
    def conversion(self) -> npt.NDArray[np.float64]: ...
    def state(self) -> tuple[float, int, float, float, float]: ...
    def gershgorin_dt(self) -> float: ...
    def implicit_solver(self) -> str | None: ...
