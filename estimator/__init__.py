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
ENTRY_POINT_GROUP = "quadsitl.estimators"  # an installed package's filters: name = "package.module:Class"
REQUIRED = ("on_imu", "on_baro", "on_gnss", "on_control", "estimate", "estimate_values", "uses_control", "time_us")

__all__ = ["make", "resolve", "argument", "FILTERS", "FilterBase", "SeedEkf", "InsEkf", "Estimate", "Health",
           "InnovationRecord", "SensorStatus"]


def _entry_points() -> dict:
    from importlib.metadata import entry_points
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def _load(spec: str):
    """The object `attr` of "module:attr" or "path/to/file.py:attr"."""
    import importlib
    import importlib.util
    import os
    import sys
    where, _, attr = spec.rpartition(":")
    if not where or not attr:
        raise ValueError(f"filter {spec!r}: want NAME, module:Class or path/to/file.py:Class")
    if _is_path(where):
        path = os.path.abspath(where)
        if not os.path.isfile(path):
            raise ValueError(f"filter {spec!r}: no such file {path}")
        name = "quadsitl_user_filter_" + os.path.splitext(os.path.basename(path))[0]
        module = sys.modules.get(name)
        if module is None or getattr(module, "__file__", None) != path:
            loader = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(loader)
            sys.modules[name] = module
            loader.loader.exec_module(module)
    else:
        try:
            module = importlib.import_module(where)
        except ImportError as err:
            raise ValueError(f"filter {spec!r}: cannot import {where} ({err})") from None
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ValueError(f"filter {spec!r}: {where} has no {attr}") from None


def resolve(name: str):
    """The factory (a class or a function of keyword options) behind a filter name: a built-in
    (FILTERS), an installed package's entry point in ENTRY_POINT_GROUP, or "module:Class" /
    "path/to/file.py:Class". ValueError saying what is wrong otherwise."""
    if name in FILTERS:
        return FILTERS[name]
    eps = _entry_points()
    if name in eps:
        return eps[name].load()
    if ":" in name:
        return _load(name)
    raise ValueError(f"unknown filter {name!r}: expected one of {sorted(FILTERS) + sorted(eps)}, "
                     f"module:Class or path/to/file.py:Class")


def canonical(name: str) -> str:
    """name, with a file path made absolute (so that the processes `quadsitl run` starts from
    elsewhere find the same file); ValueError when it does not resolve."""
    import os
    resolve(name)
    where, _, attr = name.rpartition(":")
    if where and _is_path(where):
        return f"{os.path.abspath(where)}:{attr}"
    return name


def _is_path(where: str) -> bool:
    """Whether the part before ":" of a filter name is a file (else a module to import)."""
    import os
    return where.endswith(".py") or os.sep in where


def argument(text: str) -> str:
    """argparse type of an --estimator option: `canonical`, its error as argparse's."""
    import argparse
    try:
        return canonical(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def make(name: str, **options) -> FilterBase:
    """A new filter by name (see `resolve`); options are its factory's keyword arguments. A
    filter of the user's gets only the options its factory takes (the runtime passes `origin`,
    and `baro_calibration=False` to a filter started in flight), and must have the interface of
    estimator/README.md (`REQUIRED`; FilterBase gives it)."""
    factory = resolve(name)
    if not callable(factory):
        raise ValueError(f"filter {name!r} is a {type(factory).__name__}, not a class or a function")
    if name not in FILTERS:
        options = _accepted(factory, options)
    f = factory(**options)
    missing = [m for m in REQUIRED if not hasattr(f, m)]
    if missing:
        raise ValueError(f"filter {name!r} made an object without {', '.join(missing)} "
                         f"(subclass estimator.FilterBase; estimator/README.md)")
    return f


def _accepted(factory, options: dict) -> dict:
    import inspect
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return options
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return options
    return {k: v for k, v in options.items() if k in params}
