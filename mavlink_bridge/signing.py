"""MAVLink 2 signing of the vehicle's ground-station link: the key, the timestamps, the check of
every received frame (`GcsSigning`) and what the vehicle says about a refused one
(`SigningRefusals`). No socket; `vehicle_main.py` reads the key from the command line."""
from __future__ import annotations

import hashlib
import hmac
import struct
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .vehicle_messages import log, statustext

M = mavlink

SIGNING_EPOCH_S = 1420070400  # 2015-01-01 00:00:00 UTC: signing timestamps count 10 us units from here
SIGNING_NEW_STREAM_S = 60.0  # a new stream's first timestamp may be this far behind ours (the spec's minute)
# Accepted unsigned when signing is on, as ArduPilot accepts RADIO_STATUS: they command nothing.
# An unsigned HEARTBEAT is dropped without a word (it would otherwise keep the GCS failsafe quiet
# for a ground station that is gone); the sender still receives telemetry, which is signed, not secret.
SIGNING_QUIET_IDS = frozenset({M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_RADIO_STATUS})
_SIG_LEN = 13  # link id (1), timestamp (6, little-endian), signature (6)
_SIG_TS = struct.Struct("<IH")


def signing_key(text: str) -> bytes:
    """The 32-byte secret of a --signing-key: 64 hex digits are the key itself; anything else is a
    passphrase, hashed with SHA-256 as MAVProxy's `signing setup` / `signing key` do."""
    text = text.strip()
    if not text:
        raise ValueError("the signing key is empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode("utf-8")).digest()


def signing_timestamp(unix_s: float | None = None) -> int:
    """Now (or unix_s) in the signing spec's units: 10 us since 2015-01-01."""
    return int((max(time.time() if unix_s is None else unix_s, SIGNING_EPOCH_S) - SIGNING_EPOCH_S) * 100_000)


class GcsSigning:
    """MAVLink 2 signing of one vehicle's ground-station link, without a socket.

    Outgoing: `attach(mav)` makes pymavlink sign every frame that MAVLink object packs (link id
    `link_id`), its timestamp kept at or after wall time by `refresh()`, so that a client that
    starts later (its own timestamps from its clock) still takes our frames as a new stream.
    Incoming: `check(msg)` verifies the signature block of a received frame (msg.get_msgbuf())
    itself; pymavlink's parser is not given the key. Per stream (link id, system, component)
    timestamps must increase (replay protection); a new stream may start at most a minute behind
    our timestamp. A stream's timestamp moves only on a frame whose signature is good, so forged
    frames cannot lock a ground station out by claiming a timestamp far in the future.
    """

    def __init__(self, key: bytes, link_id: int = 0, clock=time.time) -> None:
        if len(key) != 32:
            raise ValueError(f"a signing key has 32 bytes, got {len(key)}")
        self.key = bytes(key)
        self.link_id = link_id
        self.clock = clock
        self.timestamp = signing_timestamp(clock())  # ours: the last one sent or accepted
        self.streams: dict[tuple[int, int, int], int] = {}
        self.mav = None
        self.accepted = 0
        self.rejected: dict[str, int] = {}  # reason -> frames

    def attach(self, mav) -> None:
        s = mav.signing
        s.secret_key, s.sign_outgoing, s.link_id = self.key, True, self.link_id
        s.timestamp = max(s.timestamp, self.timestamp)
        self.mav = mav

    def refresh(self) -> None:
        """Our timestamp no earlier than wall time (pymavlink adds only 1 per frame sent)."""
        now = signing_timestamp(self.clock())
        self.timestamp = max(self.timestamp, now)
        if self.mav is not None:
            s = self.mav.signing
            s.timestamp = self.timestamp = max(s.timestamp, self.timestamp)

    def check(self, msg) -> str | None:
        """None if msg is correctly signed and new; else why not: 'unsigned', 'MAVLink 1',
        'badly signed' or 'replayed'. Never raises for what a frame holds."""
        try:
            buf = bytes(msg.get_msgbuf())
        except Exception:  # noqa: BLE001 - a message that was never a frame
            buf = b""
        reason = self._check(buf, msg)
        if reason is None:
            self.accepted += 1
        else:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return reason

    def _check(self, buf: bytes, msg) -> str | None:
        if not buf or buf[0] != 0xFD:
            return "MAVLink 1" if buf[:1] == b"\xfe" else "unsigned"
        if len(buf) < 12 + _SIG_LEN or not buf[2] & 0x01:
            return "unsigned"
        digest = hashlib.sha256(self.key + buf[:-6]).digest()[:6]
        if not hmac.compare_digest(digest, buf[-6:]):
            return "badly signed"
        low, high = _SIG_TS.unpack_from(buf, len(buf) - 12)
        stamp = low | high << 32
        stream = (buf[-13], buf[5], buf[6])  # link id, system, component of the frame
        last = self.streams.get(stream)
        if last is not None:
            if stamp <= last:
                return "replayed"
        else:
            now = max(self.timestamp, signing_timestamp(self.clock()))
            if stamp + int(SIGNING_NEW_STREAM_S * 100_000) < now:
                return "replayed"  # a new stream from the past: an old recording
            if len(self.streams) >= 1024:  # only good signatures get here: many links, never an attacker
                del self.streams[min(self.streams, key=self.streams.get)]
        self.streams[stream] = stamp
        self.timestamp = max(self.timestamp, stamp)
        return None


class SigningRefusals:
    """What the vehicle does with a message that signing refused: nothing, and says so, sparingly."""

    def __init__(self, signing: GcsSigning) -> None:
        self.signing = signing
        self._said: dict[tuple, float] = {}  # (message id, reason) -> wall time last said
        self._said_any = -1e9

    def refuse(self, msg, mid: int, src, reason: str, wall_s: float) -> list:
        """A message refused by signing: ignored; a STATUSTEXT to its sender and a log line, at
        most once a second per message and reason and ten a second in all (a flood costs a
        dictionary look-up per frame). HEARTBEAT and RADIO_STATUS are dropped without a word."""
        if mid in SIGNING_QUIET_IDS:
            return []
        key = (mid, reason)
        said = self._said
        last = said.get(key)
        if (last is not None and wall_s - last < 1.0) or wall_s - self._said_any < 0.1:
            return []
        if len(said) >= 256:
            for k in [k for k, t in said.items() if wall_s - t >= 1.0]:
                del said[k]
            if len(said) >= 256:
                return []
        said[key] = self._said_any = wall_s
        name = msg.get_type()
        text = f"{reason} {name} ignored"
        if len(text) <= 35:
            text += ": signing is on"
        log.warning("%s (from system %d component %d; %s)", text, src[0], src[1],
                    ", ".join(f"{n} {r}" for r, n in self.signing.rejected.items()))
        return [statustext(text, M.MAV_SEVERITY_WARNING)]
