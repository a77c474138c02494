"""Flight control for quadsitl: the seed's gain-scheduled LQR, a trajectory-tracking controller,
reference trajectories and control allocation. Pure numerics (numpy/scipy); see README.md."""
from __future__ import annotations

from .interface import ControlInput, Controller
from .lqr import LqrSettings, SeedLqrController, gain_schedule
from .lqr_tracking import LqrTrackingController
from .mixer import Allocation, Mixer
from .tracking import TrackingController, TrackingSettings
from .trajectory import CubicSegments, Reference, Scenario, box_trajectory, hover_trajectory, make_scenario

# By the vehicle's CTRL_TYPE: 0 the seed's LQR tracking the full reference, 1 the tracking
# controller, 2 the seed's own law (stationary points), both LQRs designed for the loop's delay and
# the motors' lag (flight.lqr_tracking).
CONTROLLERS = ("lqr", "tracking", "seed")


def make_controller(name: str, settings: LqrSettings | TrackingSettings | None = None) -> Controller:
    """"lqr" -> LqrTrackingController, "tracking" -> TrackingController, "seed" ->
    LqrTrackingController(track=False) (default settings if None). `SeedLqrController` is the
    seed's design for a loop without delay or motors, for analysis."""
    kinds = {"lqr": (LqrTrackingController, LqrSettings), "tracking": (TrackingController, TrackingSettings),
             "seed": (LqrTrackingController, LqrSettings)}
    if name not in kinds:
        raise ValueError(f"unknown controller {name!r}; expected one of {CONTROLLERS}")
    cls, settings_cls = kinds[name]
    if settings is None:
        settings = settings_cls()
    elif not isinstance(settings, settings_cls):
        raise TypeError(f"controller {name!r} takes {settings_cls.__name__}, got {type(settings).__name__}")
    return cls(settings, track=False) if name == "seed" else cls(settings)


def controller_settings(name: str, lqr: LqrSettings, tracking: TrackingSettings):
    """The settings controller `name` takes, of the two."""
    return tracking if name == "tracking" else lqr


__all__ = [
    "CONTROLLERS", "Allocation", "ControlInput", "Controller", "CubicSegments", "LqrSettings", "LqrTrackingController",
    "Mixer", "controller_settings",
    "Reference", "Scenario", "SeedLqrController", "TrackingController", "TrackingSettings",
    "box_trajectory", "gain_schedule", "hover_trajectory", "make_controller", "make_scenario",
]
