"""Flight control for quadsitl: the seed's gain-scheduled LQR, a trajectory-tracking controller,
reference trajectories and control allocation. Pure numerics (numpy/scipy); see README.md."""
from __future__ import annotations

from .interface import ControlInput, Controller
from .lqr import LqrSettings, SeedLqrController, gain_schedule
from .mixer import Allocation, Mixer
from .tracking import TrackingController, TrackingSettings
from .trajectory import CubicSegments, Reference, Scenario, box_trajectory, hover_trajectory, make_scenario

CONTROLLERS = ("seed", "tracking")


def make_controller(name: str, settings: LqrSettings | TrackingSettings | None = None) -> Controller:
    """"seed" -> SeedLqrController, "tracking" -> TrackingController (default settings if None)."""
    kinds = {"seed": (SeedLqrController, LqrSettings), "tracking": (TrackingController, TrackingSettings)}
    if name not in kinds:
        raise ValueError(f"unknown controller {name!r}; expected one of {CONTROLLERS}")
    cls, settings_cls = kinds[name]
    if settings is None:
        settings = settings_cls()
    elif not isinstance(settings, settings_cls):
        raise TypeError(f"controller {name!r} takes {settings_cls.__name__}, got {type(settings).__name__}")
    return cls(settings)


__all__ = [
    "CONTROLLERS", "Allocation", "ControlInput", "Controller", "CubicSegments", "LqrSettings", "Mixer",
    "Reference", "Scenario", "SeedLqrController", "TrackingController", "TrackingSettings",
    "box_trajectory", "gain_schedule", "hover_trajectory", "make_controller", "make_scenario",
]
