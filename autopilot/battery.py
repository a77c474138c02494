"""`Battery`: a LiPo pack drained by the four motors, for what a ground station shows
(BATTERY_STATUS, SYS_STATUS). SI inside; the wire units (mV, cA, hJ, %) are mavlink_bridge's.

    bat = Battery()                               # 1800 mAh, 4 cells (4S), 0.04 ohm
    bat.update(dt_s, motor_commands)              # each tick, the commands held over dt_s
    bat.voltage_v, bat.current_a, bat.consumed_mah, bat.remaining_fraction, bat.cell_voltages_v

The model, and what it leaves out:

- Motor command c in [0, 1] -> rotor speed Omega = c * Omega_max, the simulator's mapping. The
  *commanded* speed is used: the motors' 20 ms lag is ignored (it shifts the power of a step by
  20 ms, nothing more over a flight).
- Rotor mechanical power = drag torque x speed = k_Q Omega^3, with the seed vehicle's k_Q (its
  reaction-torque coefficient d, `Vehicle.yaw_coeff`), as thrust = k_T Omega^2 uses its b. At hover
  this gives 4 d (m g / 4 b)^(3/2) = 128 W for the seed's 0.923 kg.
- Electrical power of the motors = mechanical / `efficiency` (motor + ESC, one constant for every
  load: real ones peak near 0.8 at mid throttle and fall at low throttle). The avionics draw a
  constant `avionics_current_a` on top.
- Pack: `cells` identical cells in series, always balanced (every cell reads the same voltage),
  open-circuit voltage per cell from state of charge by the piecewise-linear LiPo curve
  `LIPO_OCV_TABLE` (4.20 V full, ~3.7-3.8 V over most of the discharge, 3.30 V empty), one series
  `internal_resistance_ohm` for the pack (cells, wiring, connectors). No polarisation (RC)
  dynamics, no temperature, no ageing, no rate dependence of capacity (Peukert).
- Current: the motors draw the power P at the terminal voltage, which the current itself pulls
  down: I_m = P / (V_oc - R (I_m + I_avionics)), solved exactly. If P is beyond what the pack can
  deliver at all (P > (V_oc - R I_avionics)^2 / 4 R: only with an absurd resistance), the current is
  the one of maximum power and `power_limited` is set: the motors get less than they ask.
- Integration: over each update the current is the one at the start of the interval (the commands
  are held; the state of charge changes by I dt / capacity, 1e-5 in a 10 ms tick at 20 A).
  `consumed_mah` keeps counting past empty; `remaining_fraction` stops at 0 and the
  open-circuit voltage at the empty figure.
"""
from __future__ import annotations

import bisect
import math

from quadmodel.params import SEED_VEHICLE, Vehicle

from .settings import Option

# Open-circuit voltage of one LiPo cell (V) against state of charge (0 empty .. 1 full), at rest,
# room temperature: a typical curve (flat 3.7-3.9 V plateau over most of the charge, a knee
# below 10 %). Non-decreasing, so the voltage falls monotonically as charge is used.
LIPO_OCV_TABLE: tuple[tuple[float, float], ...] = (
    (0.00, 3.30), (0.05, 3.55), (0.10, 3.65), (0.20, 3.71), (0.30, 3.75), (0.40, 3.79),
    (0.50, 3.83), (0.60, 3.87), (0.70, 3.92), (0.80, 3.99), (0.90, 4.08), (1.00, 4.20),
)


PARAMETERS: tuple[Option, ...] = (
    Option("capacity_mah", 1800.0, 10.0, 1e6, "mAh", "charge from full to empty (BATT_CAPACITY's default)"),
    Option("cells", 4, 1, 14, "1", "LiPo cells in series (4 = 4S)", integer=True),
    Option("internal_resistance_ohm", 0.04, 0.0, 1.0, "ohm", "series resistance of the whole pack"),
    Option("efficiency", 0.7, 0.05, 1.0, "1", "motor + ESC: rotor mechanical power / electrical power"),
    Option("avionics_current_a", 0.5, 0.0, 20.0, "A", "constant draw of everything but the motors"),
    Option("initial_fraction", 1.0, 0.0, 1.0, "1", "state of charge at start"),
)


def _check_table(table) -> tuple:
    try:
        rows = tuple((float(s), float(v)) for s, v in table)
    except (TypeError, ValueError):
        raise ValueError(f"ocv_table must be (state_of_charge, volts) pairs, got {table!r}") from None
    socs = [s for s, _ in rows]
    volts = [v for _, v in rows]
    if (len(rows) < 2 or socs[0] != 0.0 or socs[-1] != 1.0 or any(b <= a for a, b in zip(socs, socs[1:]))
            or any(b < a for a, b in zip(volts, volts[1:])) or not all(0.5 <= v <= 5.0 for v in volts)):
        raise ValueError("ocv_table must run from state of charge 0.0 to 1.0, strictly increasing, with "
                         f"non-decreasing cell voltages in [0.5, 5.0] V; got {rows}")
    return rows


class Battery:
    """LiPo pack state: charge used, current, terminal voltage (see the module docstring).

    capacity_mah (mAh), cells (series count), internal_resistance_ohm (pack, ohm), efficiency
    (motor + ESC), avionics_current_a (A), initial_fraction (state of charge 0..1), vehicle (its
    k_Q = yaw_coeff and Omega_max), ocv_table ((soc, V per cell) pairs). Out-of-range values raise
    ValueError naming the parameter and its range (`PARAMETERS`).
    """

    def __init__(self, capacity_mah: float = 1800.0, cells: int = 4, internal_resistance_ohm: float = 0.04,
                 efficiency: float = 0.7, avionics_current_a: float = 0.5, initial_fraction: float = 1.0,
                 vehicle: Vehicle = SEED_VEHICLE, ocv_table=LIPO_OCV_TABLE) -> None:
        given = dict(capacity_mah=capacity_mah, cells=cells, internal_resistance_ohm=internal_resistance_ohm,
                     efficiency=efficiency, avionics_current_a=avionics_current_a, initial_fraction=initial_fraction)
        v = {p.name: p.check("Battery", given[p.name]) for p in PARAMETERS}
        self.capacity_mah = v["capacity_mah"]
        self.cells = v["cells"]
        self.internal_resistance_ohm = v["internal_resistance_ohm"]
        self.efficiency = v["efficiency"]
        self.avionics_current_a = v["avionics_current_a"]
        self.initial_fraction = v["initial_fraction"]
        self.ocv_table = _check_table(ocv_table)
        self._soc_pts = [s for s, _ in self.ocv_table]
        self._ocv_pts = [u for _, u in self.ocv_table]
        self.vehicle = vehicle
        self._capacity_c = self.capacity_mah * 3.6  # coulombs (1 mAh = 3.6 C)
        # mechanical power of rotor i at command c: k_Q (c Omega_max)^3 = k c^3; electrical / efficiency
        self._k_elec_w = vehicle.yaw_coeff * vehicle.rotor_speed_max_rad_s ** 3 / self.efficiency
        self._cmd = [0.0, 0.0, 0.0, 0.0]
        self._consumed_c = 0.0
        self._energy_j = 0.0
        self.rejected_command_values = 0  # NaN/inf entries: the motor's previous command was kept
        self.clamped_command_values = 0  # entries outside [0, 1], clamped
        self.power_limited = False  # the last interval asked more power than the pack can give
        self.power_limited_updates = 0
        self.motor_power_w = 0.0  # electrical power the motors drew over the last interval
        self._current_a = self._solve_current(0.0, self.open_circuit_voltage_v)
        self._voltage_v = self.open_circuit_voltage_v - self.internal_resistance_ohm * self._current_a

    # --- the model ------------------------------------------------------------------------
    def update(self, dt_s: float, motor_commands) -> None:
        """Draw the current of four motor commands (0..1, held over dt_s seconds) for dt_s.

        NaN or inf entries keep that motor's previous command and out-of-range ones are clamped;
        both are counted (`rejected_command_values`, `clamped_command_values`). A dt_s that is not
        finite and >= 0, or other than four commands, raises ValueError (a caller's bug, not data).
        """
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s must be a finite number of seconds >= 0, got {dt_s!r}")
        if len(motor_commands) != 4:
            raise ValueError(f"want 4 motor commands in [0, 1], got {len(motor_commands)}: {motor_commands!r}")
        cmd = self._cmd
        for i in range(4):
            c = motor_commands[i]
            if 0.0 <= c <= 1.0:
                cmd[i] = float(c)
            elif isinstance(c, (int, float)) and math.isfinite(c):
                cmd[i] = 0.0 if c < 0.0 else 1.0
                self.clamped_command_values += 1
            else:
                self.rejected_command_values += 1  # NaN fails the range test too
        c1, c2, c3, c4 = cmd
        p_motors = self._k_elec_w * (c1 * c1 * c1 + c2 * c2 * c2 + c3 * c3 * c3 + c4 * c4 * c4)
        v_oc = self.open_circuit_voltage_v
        current = self._solve_current(p_motors, v_oc)
        v_t = v_oc - self.internal_resistance_ohm * current
        self.motor_power_w = (current - self.avionics_current_a) * v_t
        self._current_a = current
        self._consumed_c += current * dt_s
        self._energy_j += current * v_t * dt_s
        # the voltage now: the same current at the state of charge after the interval
        self._voltage_v = self.open_circuit_voltage_v - self.internal_resistance_ohm * current

    def _solve_current(self, p_motors_w: float, v_oc: float) -> float:
        """Pack current (A) when the motors draw p_motors_w at the terminal voltage."""
        r, i_a = self.internal_resistance_ohm, self.avionics_current_a
        a = v_oc - r * i_a  # terminal voltage with the avionics alone (> 0 for every allowed value)
        disc = a * a - 4.0 * r * p_motors_w
        self.power_limited = disc < 0.0
        if self.power_limited:
            self.power_limited_updates += 1
            return i_a + a / (2.0 * r)  # the maximum-power point
        # root of r I^2 - a I + P = 0 with the larger voltage, in the form without cancellation
        return i_a + 2.0 * p_motors_w / (a + math.sqrt(disc))

    # --- what a ground station shows -------------------------------------------------------
    @property
    def remaining_fraction(self) -> float:
        """State of charge, 1 full .. 0 empty."""
        return min(1.0, max(0.0, self.initial_fraction - self._consumed_c / self._capacity_c))

    @property
    def open_circuit_voltage_v(self) -> float:
        """Pack voltage at rest at the present state of charge (V)."""
        soc = self.remaining_fraction
        s, u = self._soc_pts, self._ocv_pts
        i = min(bisect.bisect_right(s, soc), len(s) - 1)  # s[i-1] <= soc < s[i]
        w = (soc - s[i - 1]) / (s[i] - s[i - 1])
        return self.cells * (u[i - 1] + w * (u[i] - u[i - 1]))

    @property
    def voltage_v(self) -> float:
        """Terminal voltage under the present current (V)."""
        return self._voltage_v

    @property
    def current_a(self) -> float:
        """Current drawn over the last update (A), avionics included; the avionics alone before any."""
        return self._current_a

    @property
    def consumed_mah(self) -> float:
        return self._consumed_c / 3.6

    @property
    def energy_consumed_j(self) -> float:
        """Energy drawn from the pack terminals (J)."""
        return self._energy_j

    @property
    def cell_voltages_v(self) -> tuple[float, ...]:
        """Terminal voltage per cell (V): the pack's divided evenly (cells assumed balanced)."""
        return (self._voltage_v / self.cells,) * self.cells
