"""Mission files a ground station loads as they are: QGC WPL 110 (`.waypoints`: MAVProxy's
`wp load`, QGroundControl, Mission Planner) and QGroundControl's `.plan` (JSON).

`.waypoints`: a header line `QGC WPL 110`, then one tab-separated row per item: seq, current,
frame, command, param1-4, latitude (deg), longitude (deg), altitude (m in the item's frame),
autocontinue. Row 0 is home (an absolute-frame waypoint). Read with pymavlink's own loader
(`mavwp.MAVWPLoader`, what MAVProxy uses); written here with 8 decimals of a degree (1 mm),
where `MAVWPLoader.save` writes 6 (0.1 m).

`.plan`: `{"fileType": "Plan", "mission": {"plannedHomePosition": [lat, lon, alt], "items":
[{"type": "SimpleItem", "command", "frame", "params": [p1..p4, lat, lon, alt], ...}]}}`; home
is not an item there: it becomes item 0 on reading, as QGroundControl sends it to ArduPilot.

Items come back as `mission.MissionItem` (x, y in deg * 1e7), seq numbered from 0 with home first,
each checked by `mission.check_item`; a file that breaks a rule raises MissionFileError naming the
file, the item and the rule.
"""
from __future__ import annotations

import json
import math
import os

from pymavlink import mavutil, mavwp
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .mission import GLOBAL_FRAMES, MissionItem, check_item

M = mavlink


class MissionFileError(ValueError):
    pass


def _item(seq, frame, command, params, lat, lon, alt, autocontinue=1) -> MissionItem:
    p = [float("nan") if v is None else float(v) for v in params]
    scale = 1e7 if frame in GLOBAL_FRAMES else 1.0
    return MissionItem(seq, frame, command, 0, autocontinue, p[0], p[1], p[2], p[3],
                       int(round(lat * scale)), int(round(lon * scale)), float(alt))


def _checked(path, items) -> tuple[MissionItem, ...]:
    for it in items:
        result = check_item(it)
        if result != M.MAV_MISSION_ACCEPTED:
            raise MissionFileError(f"{path}: item {it.seq} (command {it.command}, frame {it.frame}): "
                                   f"{M.enums['MAV_MISSION_RESULT'][result].name}")
    return tuple(items)


def read_mission(path) -> tuple[MissionItem, ...]:
    """The items of a `.waypoints` or `.plan` file, home first."""
    path = os.fspath(path)
    with open(path, encoding="utf-8") as f:
        head = f.read(64).lstrip()
    if head.startswith("QGC WPL"):
        return read_waypoints(path)
    if head.startswith("{"):
        return read_plan(path)
    raise MissionFileError(f"{path}: neither a QGC WPL 110 .waypoints file nor a QGroundControl .plan "
                           f"(starts with {head[:20]!r})")


def mavwp_ready() -> None:
    """mavwp builds items with mavutil's current dialect module, and passes mission_type when the
    MAVLINK20 environment variable is set: make the two agree, whichever was set last."""
    if mavutil.mavlink20() != (mavutil.mavlink.WIRE_PROTOCOL_VERSION == "2.0"):
        mavutil.set_dialect(mavutil.current_dialect)


def read_waypoints(path) -> tuple[MissionItem, ...]:
    mavwp_ready()
    loader = mavwp.MAVWPLoader()
    try:
        loader.load(os.fspath(path))
    except (mavwp.MAVWPError, ValueError, OSError) as err:
        raise MissionFileError(f"{path}: {err}") from None
    items = []
    for k in range(loader.count()):
        w = loader.wp(k)
        items.append(_item(k, w.frame, w.command, (w.param1, w.param2, w.param3, w.param4), w.x, w.y, w.z,
                           w.autocontinue))
    return _checked(path, items)


def read_plan(path) -> tuple[MissionItem, ...]:
    try:
        with open(path, encoding="utf-8") as f:
            plan = json.load(f)
        if plan.get("fileType") != "Plan":
            raise MissionFileError(f"{path}: fileType {plan.get('fileType')!r}, want 'Plan'")
        mission = plan["mission"]
        lat0, lon0, alt0 = mission["plannedHomePosition"]
        items = [_item(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, (0, 0, 0, 0), lat0, lon0, alt0)]
        for raw in mission["items"]:
            if raw.get("type") != "SimpleItem":
                raise MissionFileError(f"{path}: item {len(items)}: type {raw.get('type')!r}; only SimpleItem "
                                       f"is supported (survey and corridor patterns are not)")
            p = raw["params"]
            if len(p) != 7:
                raise MissionFileError(f"{path}: item {len(items)}: {len(p)} params, want 7")
            items.append(_item(len(items), int(raw["frame"]), int(raw["command"]), p[:4], p[4] or 0.0, p[5] or 0.0,
                               p[6] if p[6] is not None else float("nan"), int(bool(raw.get("autoContinue", True)))))
    except (KeyError, TypeError, ValueError) as err:
        if isinstance(err, MissionFileError):
            raise
        raise MissionFileError(f"{path}: not a QGroundControl plan: {type(err).__name__}: {err}") from None
    return _checked(path, items)


def _deg(v: int, frame: int) -> float:
    return v / 1e7 if frame in GLOBAL_FRAMES else float(v)


def write_waypoints(path, items) -> None:
    """items: MissionItem, home first (seq 0). Written atomically enough for a data file."""
    rows = ["QGC WPL 110"]
    for it in items:
        rows.append("\t".join((str(it.seq), "1" if it.seq == 0 else "0", str(it.frame), str(it.command),
                               *(_num(v) for v in (it.param1, it.param2, it.param3, it.param4)),
                               f"{_deg(it.x, it.frame):.8f}", f"{_deg(it.y, it.frame):.8f}", _num(it.z),
                               str(it.autocontinue))))
    with open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(rows) + "\n")


def _num(v: float) -> str:
    return "nan" if math.isnan(v) else f"{v:.6f}"


def write_plan(path, items, cruise_speed_m_s: float = 5.0, hover_speed_m_s: float = 5.0) -> None:
    """items: MissionItem, home first (it becomes plannedHomePosition)."""
    home, rest = items[0], items[1:]
    out = []
    for k, it in enumerate(rest, start=1):
        params = [None if math.isnan(v) else v for v in (it.param1, it.param2, it.param3, it.param4)]
        out.append({"type": "SimpleItem", "autoContinue": bool(it.autocontinue), "command": it.command,
                    "doJumpId": k, "frame": it.frame,
                    "params": params + [_deg(it.x, it.frame), _deg(it.y, it.frame), it.z]})
    plan = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "firmwareType": M.MAV_AUTOPILOT_ARDUPILOTMEGA, "vehicleType": M.MAV_TYPE_QUADROTOR,
                        "cruiseSpeed": cruise_speed_m_s, "hoverSpeed": hover_speed_m_s,
                        "plannedHomePosition": [home.lat_deg, home.lon_deg, home.z], "items": out},
            "geoFence": {"circles": [], "polygons": [], "version": 2},
            "rallyPoints": {"points": [], "version": 2}}
    with open(path, "w", encoding="utf-8") as f:
        json.dump(plan, f, indent=2)
        f.write("\n")
