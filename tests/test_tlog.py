"""The project's one tlog writer and one tlog reader: round trips, damaged and cut-short logs,
MAVLink 1 beside MAVLink 2, and agreement with pymavlink's own tlog reader."""
import io
import os
import struct
import subprocess
import sys

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge.codec import Codec
from mavlink_bridge.tlog import TlogReader, TlogWriter

M = mavlink


def frames():
    codec = Codec(1, 1)
    hb2 = codec.pack(M.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3))
    att = codec.pack(M.MAVLink_attitude_message(1234, 0.1, -0.2, 0.3, 0.0, 0.0, 0.01))
    hb1 = M.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3).pack(M.MAVLink(None, 7, 1), force_mavlink1=True)
    return [hb2, att, hb1]


def test_records_come_back_as_written_from_a_file_and_from_bytes(tmp_path):
    path = tmp_path / "a.tlog"
    with TlogWriter(str(path)) as w:
        w.write_frames(frames(), t_us=1_700_000_000_000_000)
        w.write_datagram(b"".join(frames()), t_us=1_700_000_000_000_001)  # one record per frame
        assert w.records == 6
    buffer = io.BytesIO()
    TlogWriter(buffer).write_datagram(b"".join(frames() * 2), t_us=5)
    for source, stamps in ((str(path), [1_700_000_000_000_000] * 3 + [1_700_000_000_000_001] * 3),
                           (buffer.getvalue(), [5] * 6)):
        reader = TlogReader(source)
        records = list(reader.records())
        assert [f for _, f in records] == frames() * 2 and [t for t, _ in records] == stamps
        assert reader.bad == 0 and not reader.truncated
        msgs = [m for _, m in reader.messages()]
        assert [m.get_type() for m in msgs] == ["HEARTBEAT", "ATTITUDE", "HEARTBEAT"] * 2
        assert msgs[2].get_srcSystem() == 7 and abs(msgs[1].roll - 0.1) < 1e-7  # float32 on the wire


def test_pymavlink_reads_our_tlogs_as_we_do(tmp_path):
    path = tmp_path / "b.tlog"
    with TlogWriter(str(path)) as w:
        for k in range(20):
            w.write_frames(frames(), t_us=1_700_000_000_000_000 + k * 10_000)
    ours = [(t, m.get_type(), m.get_msgbuf()) for t, m in TlogReader(str(path)).messages()]
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    theirs = []
    while (m := conn.recv_match()) is not None:
        theirs.append((int(round(m._timestamp * 1e6)), m.get_type(), bytes(m.get_msgbuf())))
    conn.close()
    assert ours == theirs and len(ours) == 60


def test_a_damaged_stretch_is_skipped_and_counted_and_a_cut_short_record_left_out():
    good = b"".join(b"\x00" * 7 + b"\x01" + f for f in frames())
    data = good + b"\x55" * 40 + good + good[:-5]  # garbage, then records, then a record cut short
    reader = TlogReader(data)
    got = [f for _, f in reader.records()]
    assert got == frames() * 2 + frames()[:2]
    assert reader.bad == 40 and reader.truncated
    types = [m.get_type() for _, m in reader.messages()]
    assert types.count("ATTITUDE") == 3  # the three whole copies of it; the cut-short heartbeat is gone


def test_a_tlog_buffer_holds_the_bytes_a_writer_would_have_written():
    """`TlogBuffer` (the in-process flight's recorder) keeps datagrams whole and splits them at
    the end, compiled: the same records, byte for byte, as `TlogWriter.write_datagram` writing
    each as it came, with a signed frame and malformed datagrams among them (cut short, trailing garbage, a bad
    length byte in front, too short for any frame), and read in two parts."""
    import random

    from mavlink_bridge.tlog import TlogBuffer
    rng = random.Random(3)
    hb2 = frames()[0]
    ftp = Codec(1, 1).pack(M.MAVLink_file_transfer_protocol_message(0, 1, 1, [1 + k % 200 for k in range(251)]))
    assert ftp[1] == 254  # a payload whose length plus the header's overflows a byte
    kinds = frames() + [hb2[:2] + b"\x01" + hb2[3:] + bytes(13), ftp]  # a signed frame's length: 13 bytes more
    datagrams = []
    for _ in range(400):
        data = b"".join(rng.choice(kinds) for _ in range(rng.randint(1, 4)))
        r = rng.random()
        if r < 0.1:
            data = data[:-3]
        elif r < 0.2:
            data += bytes(rng.randint(1, 12))
        elif r < 0.25:
            data = bytes([0xFD, 200]) + data
        elif r < 0.3:
            data = bytes(rng.randint(1, 7))
        datagrams.append((bytearray(data) if r > 0.95 else data, rng.randint(0, (1 << 64) - 1)))
    written = io.BytesIO()
    buffer, writer = TlogBuffer(), TlogWriter(written)
    first = None
    for k, (data, stamp) in enumerate(datagrams):
        writer.write_datagram(data, stamp)
        buffer.write_datagram(data, stamp)
        if k == 150:
            first = buffer.getvalue()
    buffer.write_datagram(b"", 5)  # nothing, as a writer writes nothing for it
    assert buffer.getvalue() == written.getvalue() and buffer.getvalue().startswith(first)
    assert buffer.records == writer.records > 900
    for bad in (-1, 1 << 64):  # refused as a TlogWriter refuses them
        for sink in (buffer, writer):
            try:
                sink.write_datagram(frames()[0], bad)
            except struct.error:
                pass
            else:
                raise AssertionError(f"stamp {bad} accepted")
    assert buffer.getvalue() == written.getvalue()


def test_a_tlog_buffer_splits_as_python_what_it_splits_compiled():
    """The same comparison with the kernels run as the Python they are (NUMBA_DISABLE_JIT=1, as
    `tests/test_kernels.py` flies): NumPy's uint8 arithmetic must not wrap a frame's length."""
    out = subprocess.run([sys.executable, "-c", "import test_tlog; test_tlog.test_a_tlog_buffer_holds_the_bytes_a_"
                          "writer_would_have_written()"], cwd=os.path.dirname(os.path.abspath(__file__)),
                         env={**os.environ, "NUMBA_DISABLE_JIT": "1"}, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]

