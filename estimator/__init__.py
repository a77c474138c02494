"""State estimators of quadsitl: pure numerics (numpy/scipy), no sockets, no MAVLink.

    import estimator
    f = estimator.make("ins")          # or "seed", with keyword options (see README.md)
    f.on_imu(imu_sample); f.on_baro(baro_sample); f.on_gnss(gnss_sample); f.on_control(t_us, u)
    est = f.estimate()                 # immutable Estimate: position_ned, velocity_ned, ...

Contract, units and rates: estimator/README.md.
"""
from __future__ import annotations

from .base import FilterBase
from .ins_ekf import InsEkf
from .records import Estimate, Health, InnovationRecord, SensorStatus
from .seed_ekf import SeedEkf

FILTERS = {"seed": SeedEkf, "ins": InsEkf}

__all__ = ["make", "FILTERS", "FilterBase", "SeedEkf", "InsEkf", "Estimate", "Health", "InnovationRecord",
           "SensorStatus"]


def make(name: str, **options) -> FilterBase:
    """A new filter by name ("seed" or "ins"); options are its constructor's keyword arguments."""
    try:
        cls = FILTERS[name]
    except KeyError:
        raise ValueError(f"unknown filter {name!r}: expected one of {sorted(FILTERS)}") from None
    return cls(**options)
