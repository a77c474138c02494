"""MAVSDK (PyPI `mavsdk` 4.x, its asyncio API) flies the running vehicle.

Connect, wait for health, arm, take off to 10 m, upload a mission, start it, see it finish, land,
and see the vehicle disarm itself. What each step needs from the vehicle, and where that comes
from, is in tests/CLIENT_NOTES.md.

`mavsdk` 4.x is the native binding. It loads libcmavsdk.so into this process and starts no
mavsdk_server. The old `System().connect(system_address=...)` is the gRPC 3.x API and raises
TypeError here. `Mavsdk.destroy()` (the `async with` exit) stops MAVSDK's threads and closes its
socket. The blocking C calls run in an executor of our own, which is shut down without waiting
so that a call still blocked cannot hang the test.

Uses the `vehicle_stack` fixture (tests/conftest.py): `python -m quadsitl run --lockstep --seed 1
--out 127.0.0.1:{gcs_port}`. Sim time runs much faster than wall time, so the test waits on
events, never on wall-clock sleeps of sim durations.
"""
from __future__ import annotations

import asyncio
import concurrent.futures
import math
import time

import pytest

import mavsdk  # noqa: E402  (a test dependency: the test must run, not skip)
if int(mavsdk.__version__.split(".")[0]) < 4:
    pytest.skip(f"needs the native mavsdk 4.x binding, found {mavsdk.__version__}", allow_module_level=True)

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync  # noqa: E402

try:  # pytest-timeout is not a dependency; the test keeps its own deadlines as well
    import pytest_timeout  # noqa: F401
    _timeout = pytest.mark.timeout(240)
except ImportError:
    def _timeout(f):
        return f

STEP_S = 60.0          # wall-clock limit for any one step
TEST_S = 200.0         # wall-clock limit for the whole flight
TAKEOFF_ALT_M = 10.0
EARTH_R_M = 6378137.0
RETRYABLE_ARM = {ActionResult.COMMAND_DENIED, ActionResult.TIMEOUT, ActionResult.BUSY}


class MavsdkLog:
    """MAVSDK's own log lines, kept for failure messages (and still printed as usual)."""

    def __init__(self):
        self.lines: list[str] = []

    def __call__(self, level, message, file, line) -> bool:
        self.lines.append(f"[{level.name}] {message}")
        return False  # keep MAVSDK's default printing too

    def tail(self, n=25) -> str:
        return "\n".join(self.lines[-n:])


async def wait_for_value(poll, ok, what: str, timeout_s: float = STEP_S, period_s: float = 0.05):
    """Poll the coroutine function `poll` until `ok(value)`; return the value, or fail naming the last one."""
    deadline = time.monotonic() + timeout_s
    value = None
    while True:
        value = await poll()
        if ok(value):
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}; last value: {value}")
        await asyncio.sleep(period_s)


def offset(lat_deg: float, lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    dlat = math.degrees(north_m / EARTH_R_M)
    dlon = math.degrees(east_m / (EARTH_R_M * math.cos(math.radians(lat_deg))))
    return lat_deg + dlat, lon_deg + dlon


def horizontal_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    n = math.radians(lat2 - lat1) * EARTH_R_M
    e = math.radians(lon2 - lon1) * EARTH_R_M * math.cos(math.radians(lat1))
    return math.hypot(n, e)


def waypoint(lat: float, lon: float, *, fly_through: bool, speed_m_s: float = float("nan")) -> MissionItem:
    # Every field spelled out. NaN means "not set": NaN speed adds no DO_CHANGE_SPEED item, NaN gimbal
    # angles add no gimbal items, NaN loiter time adds no NAV_DELAY, NaN yaw goes out as param4 = NaN.
    return MissionItem(
        latitude_deg=lat,
        longitude_deg=lon,
        relative_altitude_m=TAKEOFF_ALT_M,
        speed_m_s=speed_m_s,
        is_fly_through=fly_through,          # False -> param1 (hold) 0.5 s, True -> 0
        gimbal_pitch_deg=float("nan"),
        gimbal_yaw_deg=float("nan"),
        camera_action=MissionItem.CameraAction.NONE,
        loiter_time_s=float("nan"),
        camera_photo_interval_s=1.0,
        acceptance_radius_m=2.0,             # param2
        yaw_deg=float("nan"),                # param4
        camera_photo_distance_m=float("nan"),
        vehicle_action=MissionItem.VehicleAction.NONE,
    )


async def fly(stack, log: MavsdkLog) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)  # sysid 245, compid 190
    async with Mavsdk(config) as sdk:
        # udpin:// binds 127.0.0.1:gcs_port and answers whoever sends there (the vehicle's port).
        # udp://:P still works but is deprecated; udpin:// needs an address (0.0.0.0 for all interfaces).
        await sdk.add_any_connection(f"udpin://127.0.0.1:{stack.gcs_port}")
        system = await sdk.first_autopilot(timeout_s=STEP_S)
        assert system is not None, f"no autopilot (HEARTBEAT from component 1) within {STEP_S:.0f} s"
        assert await system.autopilot_type() == Autopilot.ARDUPILOT
        assert await system.vehicle_type() == Vehicle.MULTICOPTER

        telemetry = TelemetryAsync(system)
        action = ActionAsync(system)
        mission = MissionAsync(system)

        # Health: GPS present+healthy in SYS_STATUS -> global (and local) position ok; a HOME_POSITION
        # -> home ok; the PREARM_CHECK health bit -> armable.
        health = await wait_for_value(
            telemetry.health,
            lambda h: h.is_global_position_ok and h.is_local_position_ok and h.is_home_position_ok and h.is_armable,
            "health: global, local and home position ok, armable")
        home = await telemetry.home()
        assert math.isfinite(home.latitude_deg) and math.isfinite(home.longitude_deg), home
        position = await telemetry.position()
        # Loose on purpose: this is "home is where the vehicle stands", not the estimator's accuracy.
        from_home = horizontal_m(home.latitude_deg, home.longitude_deg, position.latitude_deg, position.longitude_deg)
        assert from_home < 5.0, f"at rest {from_home:.1f} m from HOME_POSITION"
        assert abs(position.relative_altitude_m) < 1.0, f"at rest {position.relative_altitude_m:.2f} m above home"
        assert not await telemetry.armed()

        # Arm. The vehicle may refuse (PreArm) for a moment after reporting armable; retry until the deadline.
        deadline = time.monotonic() + STEP_S
        while True:
            try:
                await action.arm()
                break
            except ActionError as err:
                if err.result not in RETRYABLE_ARM or time.monotonic() > deadline:
                    raise AssertionError(f"arm refused: {err}; health {health}\n{log.tail()}") from err
                await asyncio.sleep(0.5)
        await wait_for_value(telemetry.armed, bool, "HEARTBEAT with SAFETY_ARMED")

        # Take off: for ArduPilot MAVSDK sends DO_SET_MODE GUIDED, then NAV_TAKEOFF with param7 = 10 m.
        await action.set_takeoff_altitude(TAKEOFF_ALT_M)
        assert (await action.get_takeoff_altitude()) == pytest.approx(TAKEOFF_ALT_M)
        await action.takeoff()
        await wait_for_value(telemetry.flight_mode, lambda m: m == FlightMode.OFFBOARD,
                             "GUIDED in HEARTBEAT (MAVSDK calls it Offboard)")
        max_alt = 0.0

        def climbed(p):
            nonlocal max_alt
            max_alt = max(max_alt, p.relative_altitude_m)
            return p.relative_altitude_m >= TAKEOFF_ALT_M - 0.5

        await wait_for_value(telemetry.position, climbed, f"relative altitude {TAKEOFF_ALT_M - 0.5} m")
        await wait_for_value(telemetry.in_air, bool, "EXTENDED_SYS_STATE landed_state IN_AIR")
        # Hover for 20 s of simulated time (the vehicle's clock, read beside MAVSDK): it must hold ~10 m.
        t_end = stack.clock.now_s() + 20.0
        while stack.clock.now_s() < t_end:
            p = await telemetry.position()
            max_alt = max(max_alt, p.relative_altitude_m)
            assert abs(p.relative_altitude_m - TAKEOFF_ALT_M) < 1.5, f"not holding {TAKEOFF_ALT_M} m: {p}"
            await asyncio.sleep(0.05)
        assert max_alt < TAKEOFF_ALT_M + 1.5, f"overshoot to {max_alt:.2f} m"
        assert await telemetry.flight_mode() == FlightMode.OFFBOARD

        # Mission: a 20 m square's three far corners and back over home, all at 10 m above home. A speed
        # on the first item makes MAVSDK add a DO_CHANGE_SPEED item in MAV_FRAME_MISSION (2). Five
        # MAVLink items, seq 0..4, item 0 a frame-3 waypoint (flown, not home).
        corners = [(20.0, 0.0), (20.0, 20.0), (0.0, 20.0), (0.0, 0.0)]
        points = [offset(home.latitude_deg, home.longitude_deg, n, e) for n, e in corners]
        items = [waypoint(lat, lon, fly_through=i < len(points) - 1, speed_m_s=5.0 if i == 0 else float("nan"))
                 for i, (lat, lon) in enumerate(points)]
        await mission.set_return_to_launch_after_mission(False)
        await mission.upload_mission(MissionPlan(items))

        # Start: MAVSDK sends DO_SET_MODE AUTO, then MISSION_START (300); both must be ACCEPTED.
        await mission.start_mission()
        await wait_for_value(telemetry.flight_mode, lambda m: m == FlightMode.MISSION, "AUTO (MAVSDK: Mission)")

        # Finished: needs a MISSION_ITEM_REACHED and a MISSION_CURRENT after the upload, then
        # MISSION_CURRENT.mission_state COMPLETE (5); with mission_state 0 (unknown) a reached seq
        # equal to the last item is enough instead.
        seen = []

        async def finished():
            progress = await mission.mission_progress()
            if not seen or (progress.current, progress.total) != seen[-1]:
                seen.append((progress.current, progress.total))
            return await mission.is_mission_finished()

        await wait_for_value(finished, bool, f"is_mission_finished (progress so far {seen})", timeout_s=STEP_S)
        currents = [c for c, _ in seen if c >= 0]
        assert currents == sorted(currents), f"mission progress went backwards: {seen}"
        assert seen[-1] == (len(items), len(items)), f"finished with progress {seen[-1]}, expected all {len(items)}"
        p = await telemetry.position()
        last_lat, last_lon = points[-1]
        assert horizontal_m(last_lat, last_lon, p.latitude_deg, p.longitude_deg) < 3.0, \
            f"mission 'finished' {horizontal_m(last_lat, last_lon, p.latitude_deg, p.longitude_deg):.1f} m " \
            f"from its last waypoint"
        assert abs(p.relative_altitude_m - TAKEOFF_ALT_M) < 1.5, p
        assert await telemetry.armed()

        # Land (NAV_LAND, param4 NaN) and see the vehicle disarm itself on the ground.
        await action.land()
        await wait_for_value(telemetry.flight_mode, lambda m: m == FlightMode.LAND, "LAND mode in HEARTBEAT")
        await wait_for_value(telemetry.armed, lambda armed: not armed, "the vehicle to disarm itself after landing")
        p = await telemetry.position()
        assert abs(p.relative_altitude_m) < 1.0, f"disarmed at {p.relative_altitude_m:.2f} m above home"
        assert horizontal_m(last_lat, last_lon, p.latitude_deg, p.longitude_deg) < 3.0, p
        await wait_for_value(telemetry.landed_state, lambda s: s == LandedState.ON_GROUND,
                             "EXTENDED_SYS_STATE landed_state ON_GROUND")
        assert not await telemetry.in_air()


def run_flight(stack) -> None:
    """Run fly() on a private loop and executor; nothing MAVSDK started outlives this call."""
    log = MavsdkLog()
    mavsdk.log_subscribe(log)
    loop = asyncio.new_event_loop()
    executor = concurrent.futures.ThreadPoolExecutor(max_workers=8, thread_name_prefix="mavsdk-call")
    loop.set_default_executor(executor)
    try:
        loop.run_until_complete(asyncio.wait_for(fly(stack, log), TEST_S))
    except asyncio.TimeoutError as err:
        raise AssertionError(f"MAVSDK flight took over {TEST_S:.0f} s\n{log.tail()}") from err
    except AssertionError as err:
        raise AssertionError(f"{err}\n--- MAVSDK log ---\n{log.tail()}") from None
    finally:
        executor.shutdown(wait=False, cancel_futures=True)
        loop.close()
        mavsdk.log_unsubscribe()


@pytest.mark.realtime
@_timeout
def test_mavsdk_connect_arm_takeoff_mission_land(vehicle_stack):
    t0 = time.monotonic()
    run_flight(vehicle_stack)
    print(f"MAVSDK flight took {time.monotonic() - t0:.1f} s of wall time")
