"""The MAVLink codec of every node and transport: framing, parsing, CRC, signing, fast paths.

One `Codec` per sender identity (system, component): `pack(msg)` frames a pymavlink message, or
a record `parse` made of a received one, with the next sequence number (and signs it when the
codec's pymavlink `MAVLink` has signing on);
`parse(datagram)` returns the valid messages of one datagram and counts, never raises on, what is
malformed (bad CRC, unknown id, bad prefix, truncated frame). Several frames in one datagram are
the normal case here: each node sends one datagram per tick (PERFORMANCE.md: one wake-up instead
of three). Transports (`mavlink_bridge.transport`, `mavlink_bridge.tlog`) move the bytes; nothing
there frames or parses.

pymavlink does the framing and the dialect. For the few message types every tick carries, fast
paths below pack and unpack the same bytes and fields as pymavlink, much faster: struct, and for
the vehicle's command and the estimate compiled writers (`kernels`); `tests/test_wire_fast.py`
holds them to pymavlink's bytes and fields, and anything they do not cover (signing, MAVLink 1, a
bad CRC, an unknown id) is left to pymavlink.
"""
from __future__ import annotations

import collections
import operator
import struct
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import wire

# --- fast paths for the per-tick messages -----------------------------------------------------------
# Why: pymavlink frames a message in ~4 us (a message object, a header object, a bytearray grown
# four times) and parses ~7 us per frame (a state machine fed the datagram slice by slice, then a
# message object). The estimator process does both at every tick for the same few message types:
# 32 of its 93 us per tick (bench/bench_estimator.py, Box). For those types the frames are packed
# and unpacked here with precompiled structs, or written by compiled code; the bytes and the
# decoded fields are pymavlink's (tests/test_wire_fast.py: header, sequence number, trailing-zero
# trimming, CRC extra), and anything these paths do not cover (signing, MAVLink 1, a bad CRC, an
# unknown id, an extended payload) is handed to pymavlink. Measured in isolation: 8.1 us -> 1.6 us
# to parse the ins filter's datagram (HIGHRES_IMU, the forwarded command skipped), 15.7 us ->
# 3.1 us the seed's (both); the packing's figures are in each packer's docstring.
_MAV2_HEADER = "<BBBBBBBHB"  # marker, len, incompat, compat, seq, sysid, compid, id (low 16, high 8)
_MAV2_HEADER_LEN = 10
_new_tuple = tuple.__new__
_CRC_FORMAT = struct.Struct("<H")

if mavlink.mcrf4xx is not None:  # fastcrc, as pymavlink itself uses when it is installed
    _crc16 = mavlink.mcrf4xx
else:
    def _crc16(buf: bytes, crc: int) -> int:
        x = mavlink.x25crc()
        x.crc = crc
        x.accumulate(bytes(buf))
        return x.crc


def crc_matches(frame: bytes, crc_extra: bytes) -> bool:
    """Whether the CRC of an unsigned MAVLink 2 frame is right, with its type's CRC extra (one byte)."""
    end = len(frame) - 2
    return _crc16(crc_extra, _crc16(frame[1:end], 0xFFFF)) == frame[end] | frame[end + 1] << 8


# The per-tick frames written by compiled code (`kernels`), which knows their layouts by heart:
# checked against the dialect when it is first loaded, at the first frame it writes (it brings
# numba, 0.3 s, which a module reading tlogs or a ground station's script need not load). The
# frames are written into one buffer, a frame or two at a time, and copied out as bytes.
_LPN, _ATT = mavlink.MAVLink_local_position_ned_message, mavlink.MAVLink_attitude_message
_HAC = mavlink.MAVLink_hil_actuator_controls_message
_FRAME_BUFFER = np.zeros(2 * (_MAV2_HEADER_LEN + 255 + 2), dtype=np.uint8)
_F32 = np.zeros(1, dtype=np.float32)  # the float32 conversion's scratch, and its bits
_F32_BITS = _F32.view(np.uint32)
_writers = None  # mavlink_bridge.kernels, once loaded (`_frame_writers`)


def _frame_writers():
    """mavlink_bridge.kernels, imported (and its layouts checked) at the first call."""
    global _writers
    if _writers is None:
        from . import kernels
        for cls, layout in ((_HAC, (kernels.HAC_ID, kernels.HAC_CRC_EXTRA, "QQ16fB")),
                            (_LPN, (kernels.LPN_ID, kernels.LPN_CRC_EXTRA, "Iffffff")),
                            (_ATT, (kernels.ATT_ID, kernels.ATT_CRC_EXTRA, "Iffffff"))):
            if (cls.id, cls.crc_extra, cls.unpacker.format.lstrip("<")) != layout:
                raise ImportError(f"{cls.msgname} changed in the dialect: id {cls.id}, CRC extra {cls.crc_extra}, "
                                  f"layout {cls.unpacker.format}; mavlink_bridge.kernels writes {layout}")
        _writers = kernels
    return _writers


def compiled_framing(mav) -> bool:
    """Whether the compiled frame writers (`mavlink_bridge.kernels`, and the nodes' chains in
    `runtime.kernels`) frame for this link: unsigned, its system and component ids a byte each.
    Anything else is pymavlink's (signing) or struct's to refuse (ids beyond a byte)."""
    return not mav.signing.sign_outgoing and 0 <= mav.srcSystem <= 0xFF and 0 <= mav.srcComponent <= 0xFF


def pack_position_attitude(mav, time_us: int, values) -> bytes:
    """The frames of LOCAL_POSITION_NED and ATTITUDE of an estimate's `values` (16 floats:
    position, velocity, euler, quaternion, omega) packed by mav: the bytes of
    local_position_ned(time_us, values[0:3], values[3:6]).pack(mav)
    + attitude(time_us, values[6:9], values[13:16]).pack(mav), without the message objects.

    The frames take the sequence numbers mav.seq and mav.seq + 1, and mav.seq is advanced past
    both, as two `pack_next` calls would. They are written by the compiled
    `kernels.position_attitude_frames` (MAVLink 2's trimming of trailing zeros included: 2.3 ->
    1.9 us against the struct path it replaced, microbenchmark); a value beyond float32 is
    refused as struct refuses it (OverflowError, mav.seq where it was); a signed link is left to
    pymavlink.
    """
    ms = (time_us // 1000) & 0xFFFFFFFF
    sysid, compid = mav.srcSystem, mav.srcComponent
    if compiled_framing(mav):
        seq = mav.seq
        pn, pe, pd, vn, ve, vd, phi, theta, psi, _, _, _, _, p, q, r = values
        # floats for the kernel (a filter of the user's may give ints or numpy scalars: each type
        # would be a compilation of its own, in the flight)
        n = (_writers or _frame_writers()).position_attitude_frames(
            _FRAME_BUFFER, seq, sysid, compid, ms, float(pn), float(pe), float(pd), float(vn), float(ve), float(vd),
            float(phi), float(theta), float(psi), float(p), float(q), float(r), _F32, _F32_BITS)
        if n < 0:
            raise OverflowError("float too large to pack with f format")  # struct's words
        mav.seq = (seq + 2) & 0xFF
        return _FRAME_BUFFER[:n].tobytes()
    return (pack_next(wire.local_position_ned(time_us, values[0:3], values[3:6]), mav)
            + pack_next(wire.attitude(time_us, values[6:9], values[13:16]), mav))


def warm_up_frames() -> None:
    """Load (or compile, the first time) the compiled writers of the per-tick frames: a process
    calls this with `quadmodel.jit.warm_up`, before it joins a lockstep clock (which would
    otherwise wait for a compilation at its first frame)."""
    mav = mavlink.MAVLink(None, 1, 1)
    pack_hil_actuator_controls(mav, 10_000, (0.5, 0.5, 0.5, 0.5))
    pack_position_attitude(mav, 10_000, [0.5] * 16)


def pack_next(msg, mav) -> bytes:
    """msg framed by mav with the next sequence number. pymavlink's `msg.pack(mav)` uses mav.seq
    but only `MAVLink.send` advances it; without this every frame would carry the same number,
    and a ground station reads sequence gaps as packet loss.

    Unsigned MAVLink 2 frames of message types without string fields are framed here from the
    message's fields (`_Packer`: pymavlink's payload struct, its trailing-zero trimming, header
    and CRC extra; 6.1 us -> 2.4 us for a HIGHRES_IMU, best of five on the 2.4 GHz machine);
    signed links and string fields go to
    pymavlink. A `FrameDecoder` record is framed as the message it was decoded from (the vehicle
    relays the simulator's sensor messages so, without making the pymavlink message). The bytes
    are pymavlink's (tests/test_wire_fast.py)."""
    if not mav.signing.sign_outgoing:
        cls = type(msg)
        packer = _PACKERS.get(cls)
        if packer is None:  # a record's fields are its message's (same names): its message's packer
            packer = _PACKERS[cls] = _Packer.of(getattr(cls, "message_class", cls))
        if packer:
            return _framed_next(packer.frame, msg, mav)
    if isinstance(msg, tuple):  # a `FrameDecoder` record: pymavlink frames its message
        msg = type(msg).message_class(*msg[:-1])
    data = msg.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return data


def pack_fields(msg_class, fields: tuple, mav) -> bytes:
    """The bytes of pack_next(msg_class(*fields), mav) without the message object (a HIGHRES_IMU
    3.8 -> 2.1 us with its fields made, medians of seven alternate passes of 5000): for message
    types whose fields go on the wire in the order they are declared, without arrays or strings
    (`wire.plain_fields`), such as HIGHRES_IMU, which the simulator sends every tick; fields: all
    of them, extensions included (ValueError otherwise, the sequence number left as it was). A
    signed link is left to pymavlink."""
    packer = _PACKERS.get(msg_class)
    if packer is None:
        packer = _PACKERS[msg_class] = _Packer.of(msg_class)
    if not (packer and packer.plain):
        raise ValueError(f"{msg_class.msgname}: pack_fields needs a message type whose fields go on the wire "
                         f"in declared order, without arrays or strings")
    if len(fields) != len(msg_class.fieldnames):
        raise ValueError(f"{msg_class.msgname}: pack_fields needs all {len(msg_class.fieldnames)} fields "
                         f"(extensions included), got {len(fields)}")
    if not mav.signing.sign_outgoing:
        return _framed_next(packer.frame_values, fields, mav)
    return pack_next(msg_class(*fields), mav)


def _framed_next(frame, what, mav) -> bytes:
    """frame(what, seq, sysid, compid) (a `_Packer`'s) with mav's next sequence number, advanced
    once the frame is made (a value struct refuses raises first, the number where it was)."""
    seq = mav.seq
    data = frame(what, seq, mav.srcSystem, mav.srcComponent)
    mav.seq = (seq + 1) & 0xFF
    return data


def pack_payload(msg_class, payload: tuple, mav) -> bytes:
    """The bytes of pack_next(msg, mav) for the message msg whose payload struct packs `payload`:
    its fields in the wire's order (`ordered_fieldnames`), an array's elements in line (as
    `wire.gps_raw_int_payload` and `wire.hil_state_quaternion_payload` give them), for message
    types without strings. No message object is made, no field reordered, no array flattened: the
    simulator's 10 Hz GPS_RAW_INT and HIL_STATE_QUATERNION. ValueError for a string type or a
    payload of the wrong length, the sequence number left as it was; a signed link is left to
    pymavlink (the message made from the payload)."""
    packer = _PACKERS.get(msg_class)
    if packer is None:
        packer = _PACKERS[msg_class] = _Packer.of(msg_class)
    if not packer:
        raise ValueError(f"{msg_class.msgname}: pack_payload needs a message type without strings")
    if len(payload) != packer.count:
        raise ValueError(f"{msg_class.msgname}: pack_payload needs the {packer.count} values of the payload "
                         f"(arrays' elements in line), got {len(payload)}")
    if not mav.signing.sign_outgoing:
        return _framed_next(packer.frame_payload, payload, mav)
    return pack_next(msg_class(*_fields_of_payload(msg_class, payload)), mav)


def _fields_of_payload(msg_class, payload) -> list:
    """The message's fields (declared order, arrays as lists) of a payload in the wire's order."""
    wire_fields, i = [], 0
    for n in msg_class.lengths:  # in the wire's order
        wire_fields.append(payload[i] if n == 1 else list(payload[i:i + n]))
        i += n
    return [wire_fields[o] for o in msg_class.orders]


class _Packer:
    """Frames one message type's unsigned MAVLink 2 frames as pymavlink's `_pack` does."""

    __slots__ = ("values", "lengths", "pack", "crc_extra", "id_low", "id_high", "plain", "count")
    _HEADER = struct.Struct(_MAV2_HEADER)

    @classmethod
    def of(cls, msg_class):
        """The packer of msg_class, or False where pymavlink must do it (strings, no payload struct)."""
        if not hasattr(msg_class, "unpacker") or any(t.startswith("char") for t in msg_class.fieldtypes):
            return False
        return cls(msg_class)

    def __init__(self, msg_class) -> None:
        names = msg_class.ordered_fieldnames  # wire order
        self.values = operator.attrgetter(*names) if len(names) > 1 else (lambda m, n=names[0]: (getattr(m, n),))
        # arrays (lists, tuples, bytes): their first n elements go in one by one, as pymavlink indexes them
        self.lengths = tuple(msg_class.lengths) if any(n > 1 for n in msg_class.lengths) else None
        self.count = sum(msg_class.lengths)  # the payload's values, arrays' elements in line
        self.pack = msg_class.unpacker.pack
        self.crc_extra = bytes((msg_class.crc_extra,))
        self.id_low, self.id_high = msg_class.id & 0xFFFF, msg_class.id >> 16
        self.plain = wire.plain_fields(msg_class)  # framed from a tuple of its fields by pack_fields

    def frame(self, msg, seq: int, sysid: int, compid: int) -> bytes:
        return self.frame_values(self.values(msg), seq, sysid, compid)

    def frame_values(self, values, seq: int, sysid: int, compid: int) -> bytes:
        """The frame of a message whose fields, in wire order, are `values`."""
        if self.lengths is not None:
            flat = []
            for v, n in zip(values, self.lengths):
                if n == 1:
                    flat.append(v)
                elif (type(v) is list or type(v) is tuple) and len(v) >= n:
                    flat.extend(v[:n])  # the elements pymavlink's v[i] for i < n would take
                else:
                    flat.extend(v[i] for i in range(n))
            values = flat
        return self.frame_payload(values, seq, sysid, compid)

    def frame_payload(self, values, seq: int, sysid: int, compid: int) -> bytes:
        """The frame of a message whose payload's values, in wire order and arrays' elements in
        line, are `values` (`pack_payload`)."""
        payload = self.pack(*values)
        plen = len(payload)
        if payload[plen - 1] == 0:  # MAVLink 2 trims trailing zeros (keeping one byte)
            payload = payload.rstrip(b"\0") or payload[:1]
            plen = len(payload)
        head = self._HEADER.pack(253, plen, 0, 0, seq, sysid, compid, self.id_low, self.id_high)
        body = head + payload
        return body + _CRC_FORMAT.pack(_crc16(self.crc_extra, _crc16(body[1:], 0xFFFF)))


_PACKERS: dict = {}


_HAC_LEN, _HAC_CRC_EXTRA = _HAC.unpacker.size, bytes((_HAC.crc_extra,))


def pack_hil_actuator_controls(mav, time_us: int, motor_commands, armed: bool = True) -> bytes:
    """The frame of hil_actuator_controls(time_us, motor_commands, armed) packed by `pack_next`,
    without the message object (the vehicle sends one every tick): an armed command of four
    controls is written by the compiled `kernels.hil_actuator_controls_frame` (2.0 -> 1.6 us
    against the struct path it replaced, microbenchmark). Anything else goes to `pack_next`: a
    disarmed command (mode 0, the payload's last byte, trimmed by MAVLink 2), a signed link, other
    numbers of controls, and what struct refuses there (a control beyond float32, ids beyond a
    byte, a time that is not an integer of 64 bits), the sequence number where it was."""
    sysid, compid = mav.srcSystem, mav.srcComponent
    if armed and compiled_framing(mav) and len(motor_commands) == 4 and type(time_us) is int and 0 <= time_us < 1 << 63:
        c0, c1, c2, c3 = motor_commands
        seq = mav.seq
        n = (_writers or _frame_writers()).hil_actuator_controls_frame(
            _FRAME_BUFFER, seq, sysid, compid, time_us, float(c0), float(c1), float(c2), float(c3),
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED, _F32, _F32_BITS)
        if n > 0:
            mav.seq = (seq + 1) & 0xFF
            return _FRAME_BUFFER[:n].tobytes()
    return pack_next(wire.hil_actuator_controls(time_us, motor_commands, armed), mav)


_HAC_FRAME_LEN = _MAV2_HEADER_LEN + _HAC_LEN + 2  # whole: an armed command's last byte (mode) is not zero
_HAC_HEAD = bytes((253, _HAC_LEN, 0))
_HAC_ID_BYTES = bytes((_HAC.id & 0xFF, (_HAC.id >> 8) & 0xFF, _HAC.id >> 16))
_HAC_FIRST = struct.Struct("<QQ4f")  # time_usec, flags, controls[0..3]
_HAC_MODE_AT = _MAV2_HEADER_LEN + _HAC_LEN - 1


def unpack_hil_actuator_controls(data: bytes):
    """(time_usec, the first four controls, mode) when data is one whole unsigned MAVLink 2
    HIL_ACTUATOR_CONTROLS frame with a right CRC (the datagram a vehicle sends the simulator
    every tick), else None: anything else is for `Codec.parse`. The fields are those of the
    frame's record (tests/test_wire_fast.py); the simulator's receive of one 6.0 -> 2.3 us (a
    microbenchmark, 20 000 frames, medians of seven alternate passes)."""
    if len(data) != _HAC_FRAME_LEN or data[:3] != _HAC_HEAD or data[7:10] != _HAC_ID_BYTES:
        return None
    end = _HAC_FRAME_LEN - 2
    if _crc16(_HAC_CRC_EXTRA, _crc16(data[1:end], 0xFFFF)) != data[end] | data[end + 1] << 8:
        return None
    t_us, _, c1, c2, c3, c4 = _HAC_FIRST.unpack_from(data, _MAV2_HEADER_LEN)
    return t_us, [c1, c2, c3, c4], data[_HAC_MODE_AT]


def _record_class(msg_class):
    """A namedtuple of msg_class's fields (pymavlink's names, in its constructor's order, arrays as
    lists) and the frame's bytes, with the getters of a pymavlink message its readers use; one per
    message type, which every decoder shares (and `pack_next` keeps one packer for)."""
    record = _RECORD_CLASSES.get(msg_class)
    if record is None:
        record = _RECORD_CLASSES[msg_class] = _new_record_class(msg_class)
    return record


_RECORD_CLASSES: dict = {}


def _new_record_class(msg_class):
    name, msgid = msg_class.msgname, msg_class.id

    class Record(collections.namedtuple(name, list(msg_class.fieldnames) + ["frame"])):
        __slots__ = ()
        message_class = msg_class  # what `pack_next` frames it as

        def get_type(self) -> str:
            return name

        def get_msgId(self) -> int:
            return msgid

        def get_seq(self) -> int:
            return self.frame[4]

        def get_srcSystem(self) -> int:
            return self.frame[5]

        def get_srcComponent(self) -> int:
            return self.frame[6]

        def get_msgbuf(self) -> bytes:
            return self.frame

    Record.__name__ = Record.__qualname__ = f"{name}_record"
    return Record


class _FrameType:
    """How to decode one message type's MAVLink 2 payload, as pymavlink's `decode` does."""

    __slots__ = ("record", "size", "crc_extra", "unpack", "unpack_from", "fields", "pick")

    def __init__(self, msg_class) -> None:
        if any(t.startswith("char") for t in msg_class.fieldtypes):
            raise ValueError(f"{msg_class.msgname}: string fields are not supported here")
        self.record = _record_class(msg_class)
        self.size = msg_class.unpacker.size
        self.crc_extra = bytes((msg_class.crc_extra,))
        self.unpack = msg_class.unpacker.unpack
        self.unpack_from = msg_class.unpacker.unpack_from
        lengths = msg_class.lengths
        # per field, (start, count) in the unpacked wire-order tuple (decode's rule); None when
        # the two orders agree and there are no arrays
        fields = [(sum(lengths[:o]), lengths[o]) for o in msg_class.orders]
        self.fields = None if fields == [(i, 1) for i in range(len(fields))] else fields
        # no arrays, only another order: the fields picked in one call
        self.pick = (operator.itemgetter(*(i for i, _ in fields))
                     if self.fields is not None and len(fields) > 1 and all(n == 1 for _, n in fields) else None)

    def make(self, values: tuple, frame: bytes):
        if self.fields is None:
            return _new_tuple(self.record, values + (frame,))
        if self.pick is not None:
            return _new_tuple(self.record, self.pick(values) + (frame,))
        return _new_tuple(self.record, [values[i] if n == 1 else list(values[i:i + n]) for i, n in self.fields]
                          + [frame])


class FrameDecoder:
    """Decodes the unsigned MAVLink 2 frames of some message types in a datagram without pymavlink's
    byte-wise parser; everything else goes to `fallback` (pymavlink), which also counts bad frames.

    The CRC (with the type's CRC extra) is checked before a frame is decoded; a frame that fails
    it is left to the fallback, to be counted there. A decoded frame is a light record rather
    than a pymavlink message (0.25 us to make instead of 1.6 us): a namedtuple of the fields
    pymavlink's `decode` gives (same names, values and order; arrays as lists), `frame` (the
    frame's bytes), and get_type(), get_msgId(), get_seq(), get_srcSystem(), get_srcComponent(),
    get_msgbuf(). Messages and records come in datagram order.
    """

    def __init__(self, msg_classes) -> None:
        self.types = {c.id: _FrameType(c) for c in msg_classes}
        self._zeros = bytes(256)

    def parse(self, data: bytes, skip_ids: frozenset, fallback) -> list:
        """Records and messages of one datagram; fallback(chunk, skip_ids) -> list parses what is
        not ours. skip_ids: message ids not to decode (their frames are cut out, as
        Codec.parse does)."""
        out = []
        i, n = 0, len(data)
        types = self.types
        while i < n:
            if data[i] != 253 or i + 12 > n or data[i + 2] != 0:  # not an unsigned MAVLink 2 frame
                out += fallback(data[i:], skip_ids)
                break
            plen = data[i + 1]
            end = i + 12 + plen
            if end > n:  # truncated
                out += fallback(data[i:], skip_ids)
                break
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            if msgid in skip_ids:
                i = end
                continue
            ft = types.get(msgid)
            if (ft is None or plen > ft.size
                    or _crc16(ft.crc_extra, _crc16(data[i + 1:end - 2], 0xFFFF)) != data[end - 2] | data[end - 1] << 8):
                out += fallback(data[i:end], skip_ids)
                i = end
                continue
            if plen == ft.size:
                values = ft.unpack_from(data, i + _MAV2_HEADER_LEN)
            else:  # MAVLink 2 trimmed the payload's trailing zeros
                values = ft.unpack(data[i + _MAV2_HEADER_LEN:end - 2] + self._zeros[:ft.size - plen])
            out.append(ft.make(values, data[i:end]))
            i = end
        return out


# --- frames in datagrams and logs -------------------------------------------------------------------
def frame_length(data: bytes, i: int) -> int:
    """Length of the MAVLink frame starting at data[i] (0 when there is none there). MAVLink 2:
    marker 0xFD, payload length, incompat flags (bit 0: signed, 13 more bytes); MAVLink 1: 0xFE.
    Kept in step with `mavlink_bridge.kernels._frame_size`, its compiled twin for `TlogBuffer`
    (tests/test_tlog.py compares their records)."""
    if len(data) - i < 8:
        return 0
    marker = data[i]
    if marker == 0xFD:
        return 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
    if marker == 0xFE:
        return 8 + data[i + 1]
    return 0


def split_frames(datagram: bytes) -> list[bytes]:
    """The frames of a datagram (ours carry several); a malformed tail is kept as one piece."""
    out, i, n = [], 0, len(datagram)
    while i < n:
        size = frame_length(datagram, i)
        if size == 0 or i + size > n:
            out.append(datagram[i:])
            break
        out.append(datagram[i:i + size])
        i += size
    return out


def without(data: bytes, skip_ids: frozenset) -> bytes:
    """data minus the MAVLink frames whose message id is in skip_ids (read from the header alone:
    MAVLink 2 id in bytes 7-9, MAVLink 1 in byte 5). Anything else ends the walk: the rest is left
    to pymavlink's robust parser."""
    i, n, kept = 0, len(data), []
    while i < n:
        marker = data[i]
        if marker == 0xFD and i + 10 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        elif marker == 0xFE and i + 6 <= n:
            size = 8 + data[i + 1]
            msgid = data[i + 5]
        else:
            kept.append(data[i:])
            break
        if msgid not in skip_ids:
            kept.append(data[i:i + size])
        i += size
    return b"".join(kept)


@dataclass
class CodecStats:
    bad_frames: int = 0  # bad CRC, unknown message id, bad prefix, truncated frame
    bad_frame_kinds: dict = field(default_factory=dict)


class Codec:
    """Frames out and messages in for one sender identity (system, component).

    fast_types: message classes decoded by `FrameDecoder` (struct, CRC checked) into light records
    instead of pymavlink messages, for the frequent traffic (the internal links' per-tick
    messages, the ground station's heartbeats and syncs, the streams it reads). skip_ids:
    message ids `parse` does not decode by default (their frames are cut out from the header
    alone: a HIL_ACTUATOR_CONTROLS costs 8 us to decode). Each datagram is parsed on its own, so a
    truncated frame cannot swallow the start of the next one.
    """

    def __init__(self, source_system: int = 1, source_component: int = 1, fast_types=(),
                 skip_ids: frozenset = frozenset()) -> None:
        self.mav = mavlink.MAVLink(None, source_system, source_component)
        self.mav.robust_parsing = True
        self._parser = mavlink.MAVLink(None, 0, 0)
        self._parser.robust_parsing = True
        self._decoder = FrameDecoder(fast_types) if fast_types else None
        self.skip_ids = frozenset(skip_ids)
        self.stats = CodecStats()

    # --- out ------------------------------------------------------------------------------------
    def pack(self, msg) -> bytes:
        """Frame one message with our system/component ids and the next sequence number."""
        return pack_next(msg, self.mav)

    def pack_fields(self, msg_class, fields: tuple) -> bytes:
        """pack(msg_class(*fields)), without the message object (`pack_fields`)."""
        return pack_fields(msg_class, fields, self.mav)

    def pack_payload(self, msg_class, payload: tuple) -> bytes:
        """The frame of the message whose payload's values are `payload`, without the message
        object (`pack_payload`)."""
        return pack_payload(msg_class, payload, self.mav)

    def pack_all(self, msgs) -> bytes:
        """One datagram of the frames of msgs, in order."""
        return b"".join(pack_next(m, self.mav) for m in msgs)

    # --- in -------------------------------------------------------------------------------------
    def parse(self, data: bytes, skip_ids: frozenset | None = None) -> list:
        """Valid messages of one datagram (records for `fast_types`, pymavlink messages otherwise),
        in datagram order; bad frames are counted, never raised."""
        skip = self.skip_ids if skip_ids is None else skip_ids
        if self._decoder is not None:
            return self._decoder.parse(data, skip, self._parse_pymavlink)
        return self._parse_pymavlink(data, skip)

    def _parse_pymavlink(self, data: bytes, skip_ids: frozenset = frozenset()) -> list:
        if skip_ids:
            data = without(data, skip_ids)
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False
        out = []
        try:
            msgs = p.parse_buffer(data) or []
        except Exception as err:  # pymavlink raises on some malformed input even when robust
            self._bad(f"parser error: {err}")
            return out
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self._bad(getattr(m, "reason", "bad data"))
            else:
                out.append(m)
        if len(p.buf) - p.buf_index > 0:
            self._bad("truncated frame")
        return out

    def _bad(self, reason: str) -> None:
        kinds = self.stats.bad_frame_kinds
        key = reason.split(" ")[0] if reason else "bad"
        kinds[key] = kinds.get(key, 0) + 1
        self.stats.bad_frames += 1
