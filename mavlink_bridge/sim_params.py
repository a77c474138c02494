"""The simulator's parameter protocol: its SIM_* fault parameters (sitl/faults.py) over MAVLink."""
from __future__ import annotations

import logging

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.faults import SIM_PARAM_BY_NAME, SIM_PARAMS
from sitl.simulation import Simulation

from .params import INT32, REAL32, Param, ParameterStore, SetOutcome, statustext

log = logging.getLogger("sitl")

SIM_COMPONENT = mavlink.MAV_COMP_ID_USER1  # 25: a simulator is no autopilot; MAVLink has no id for it
SYSTEM_ID = 1


PARAM_IDS = frozenset((mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
                        mavlink.MAVLINK_MSG_ID_PARAM_SET))
SIM_PARAM_TABLE = tuple(Param(p.name, INT32 if p.integer else REAL32, 0, p.lo, p.hi, p.unit, p.text)
                        for p in SIM_PARAMS)


class SimParamProtocol:
    """The parameter protocol for the simulator's SIM_* fault parameters (sitl/faults.py).

    handle(msg) -> replies for the sender: PARAM_VALUE for PARAM_REQUEST_LIST / _READ and PARAM_SET
    addressed to system 1, component 25 (or 0: broadcast); a refused PARAM_SET (NaN, out of range,
    not an integer) gets the old value echoed and a STATUSTEXT naming the value and the range; an
    unknown name a STATUSTEXT. An accepted change applies at the next tick boundary; its start and
    end show as "SIM: FAULT ..." in the tick datagrams. Values always read what the simulator
    flies (a pending change included), so a timed CLI injection shows here too.
    """

    def __init__(self, sim: Simulation, sysid: int = SYSTEM_ID, compid: int = SIM_COMPONENT) -> None:
        self.sim = sim
        self.sysid, self.compid = sysid, compid
        self._check = ParameterStore(SIM_PARAM_TABLE)  # validation only: values live in sim.faults

    def value(self, name: str) -> float:
        p = SIM_PARAM_BY_NAME[name]
        return float(self.sim.faults.requested(p.fault)[p.index])

    def param_value(self, name: str):
        index = next(i for i, p in enumerate(SIM_PARAMS) if p.name == name)
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), self.value(name),
                                                   SIM_PARAM_TABLE[index].type, len(SIM_PARAMS), index)

    def handle(self, msg) -> list:
        if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, self.compid):
            return []
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self.param_value(p.name) for p in SIM_PARAMS]
        if kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                return [self.param_value(SIM_PARAMS[msg.param_index].name)] if msg.param_index < len(SIM_PARAMS) else []
            name = _param_id(msg.param_id)
            return [self.param_value(name)] if name in SIM_PARAM_BY_NAME else []
        if kind == "PARAM_SET":
            return self._set(_param_id(msg.param_id), msg.param_value)
        return []

    def _set(self, name: str, value: float) -> list:
        result = self._check.check(name, value)
        if result.outcome is SetOutcome.UNKNOWN_NAME:
            log.warning("PARAM_SET %r refused: unknown parameter", name)
            return [statustext(f"SIM: unknown parameter {name}"[:50])]
        if not result.ok:
            log.warning("PARAM_SET refused: %s", result.message)
            text = result.message if len(result.message) <= 50 else result.brief or result.message
            return [self.param_value(name), statustext(text)]
        p = SIM_PARAM_BY_NAME[name]
        values = list(self.sim.faults.requested(p.fault))
        values[p.index] = result.value
        try:
            self.sim.set_fault(p.fault, values)
        except ValueError as err:  # cannot happen with the table's ranges; never crash on it
            log.warning("PARAM_SET %s refused: %s", name, err)
            return [self.param_value(name), statustext(f"{name} refused")]
        log.info("PARAM_SET %s = %g: %s from the next tick", name, result.value, p.fault)
        return [self.param_value(name)]


def _param_id(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\x00", 1)[0]
