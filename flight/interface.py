"""What every controller in `flight` takes and returns."""
from __future__ import annotations

from typing import NamedTuple, Protocol, Sequence

from .trajectory import Reference


class ControlInput(NamedTuple):
    """u = [f_t, tau_x, tau_y, tau_z]: total thrust (N, along -z body) and body torques (N m).

    Field order and names match `quadmodel.dynamics.rigid_body_derivative(x, *u)`.
    """

    f_t: float
    tau_x: float
    tau_y: float
    tau_z: float


class Controller(Protocol):
    """Called once per tick of `sample_time_s` with the state estimate and the reference."""

    sample_time_s: float

    def reset(self) -> None:
        """Forget internal state (integrators) before a new flight."""

    def control(self, x: Sequence[float], ref: Reference) -> ControlInput:
        """x: (12,) state estimate [phi theta psi p q r u v w X Y Z] (rad, rad/s, m/s, m)."""
