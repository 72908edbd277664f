#!/usr/bin/env python3
"""Writes the seed corpora in fuzz/corpus/<target>/: a few small, valid inputs per target.

Each seed is a conversation in the input format the target's body reads (see
fuzz/src/bodies.rs, `Ops`): an SLCAN session, a cannelloni packet, FT 300 replies with their
CRCs, a NETCANOEM start-up, arm twists and status reports, the built-in scenarios. Run it from
anywhere; it rewrites the seed files and leaves other files alone.
"""

import pathlib
import struct

ROOT = pathlib.Path(__file__).resolve().parent
CORPUS = ROOT / "corpus"
SCENARIOS = ROOT.parent / "hil" / "scenarios"


def write(target, name, data):
    d = CORPUS / target
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_bytes(bytes(data))


def crc16_modbus(data):
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return struct.pack("<H", crc)


def modbus(frame):
    return bytes(frame) + crc16_modbus(frame)


def fc03_reply(registers):
    body = bytes([9, 3, 2 * len(registers)]) + b"".join(struct.pack(">H", r) for r in registers)
    return modbus(body)


def stream_frame(counts):
    return modbus(b"\x20\x4e" + struct.pack("<6h", *counts))


# --- SLCAN -----------------------------------------------------------------------------------

SLCAN_LINES = [
    b"t12381122334455667788\r",
    b"t4563112233\r",
    b"T12ABCDEF2AA55\r",
    b"r1230\r",
    b"R1FFFFFFF8\r",
    b"t4563112233EA5F\r",
    b"t0000\r",
    b"z\r\x07F00\rV1013\r",
]


def slcan_pieces(stream, piece=24):
    """The adapter target's format: a length byte (n - 1), then n bytes."""
    out = b""
    for i in range(0, len(stream), piece):
        chunk = stream[i : i + piece]
        out += bytes([len(chunk) - 1]) + chunk
    return out


def client_rx(stream, piece=24):
    """The SLCAN client target's format for adapter bytes: op ((n - 1) << 3) | 4, then n bytes."""
    out = b""
    for i in range(0, len(stream), piece):
        chunk = stream[i : i + piece]
        out += bytes([((len(chunk) - 1) << 3) | 4]) + chunk
    return out


def slcan():
    for k, line in enumerate(SLCAN_LINES):
        write("slcan_line", f"line-{k}", line)
    write("slcan_line", "session", b"".join(SLCAN_LINES))

    host = (
        b"C\rS6\rZ1\rO\rt12381122334455667788\rT12ABCDEF2AA55\rr1230\rF\rV\rv\rN\r"
        b"C\rs011C\rM00000000\rmFFFFFFFF\rL\rt1230\rC\r\rO\rO\r"
    )
    write("slcan_adapter", "python-can-and-slcand", slcan_pieces(host))
    write("slcan_adapter", "bad-lines", slcan_pieces(b"S9\rt12\rX\r" + b"A" * 70 + b"\rO\r"))

    # The client queued C, S6, O on open: the adapter confirms them, then sends frames.
    answers = b"\r\r\r" + b"t12381122334455667788\rT12ABCDEF2AA5512AB\rr1230\r"
    send = bytes([0, 0x80]) + struct.pack("<H", 0x123) + bytes(range(8))
    requests = bytes([1])
    write(
        "slcan_client",
        "open-send-receive",
        client_rx(answers) + send + client_rx(b"z\r") + requests + client_rx(b"F00\rV1013\rNA123\r"),
    )
    write("slcan_client", "refused-open", client_rx(b"\r\r\x07"))


# --- cannelloni ------------------------------------------------------------------------------


def cannelloni_frame(can_id, data, rtr=False, dlc=None):
    if rtr:
        return struct.pack(">IB", can_id | 0x40000000, dlc or 0)
    return struct.pack(">IB", can_id, len(data)) + bytes(data)


def cannelloni():
    one = bytes([2, 0, 7, 0, 1]) + cannelloni_frame(0x123, [0xAB])
    write("cannelloni_packet", "one-frame", one)
    frames = [
        cannelloni_frame(0x100, range(8)),
        cannelloni_frame(0x80000000 | 0x12ABCDEF, [0xAA, 0x55]),
        cannelloni_frame(0x7FF, [], rtr=True, dlc=8),
        struct.pack(">IBB", 0x200, 0x80 | 12, 0x01) + bytes(12),  # CAN FD, skipped
        struct.pack(">IB", 0x20000000 | 0x04, 8) + bytes(8),  # error frame, skipped
        cannelloni_frame(0x180, []),
    ]
    write("cannelloni_packet", "mixed", bytes([2, 0, 255]) + struct.pack(">H", len(frames)) + b"".join(frames))
    write("cannelloni_packet", "empty", bytes([2, 0, 0, 0, 0]))

    write("cannelloni_stream", "handshake-and-frames", b"CANNELLONIv1" + b"".join(frames))
    write("cannelloni_stream", "frames-only", b"".join(frames[:3]))


# --- FT 300 ----------------------------------------------------------------------------------

FC16_START = modbus(bytes([9, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x02, 0x02, 0x00]))
FC16_ECHO = modbus(bytes([9, 0x10, 0x01, 0x9A, 0x00, 0x01]))


def ft300_stream():
    a = stream_frame([100, -200, -1500, 10, -20, 5])
    b = stream_frame([0, 0, 0, 0, 0, 0])
    write("ft300_stream", "two-frames", a + b)
    write("ft300_stream", "garbage-then-frames", b"\xff\x20\x20\x4e\x00" + a + a[:7] + b)


def device_rx(data):
    """The FT 300 device target's format for host bytes: op ((n - 1) << 2) | 2, n <= 64."""
    out = b""
    for i in range(0, len(data), 64):
        chunk = data[i : i + 64]
        out += bytes([((len(chunk) - 1) << 2) | 2]) + chunk
    return out


def tick(ms):
    """A time step (op 0) of `ms` milliseconds, at most 12.75, in the targets' 50 us units."""
    units = round(ms * 20)
    assert 0 <= units <= 255, ms
    return bytes([0, units])


def ft300_device():
    read_ft = modbus(bytes([9, 3, 0, 180, 0, 6]))
    read_fw = modbus(bytes([9, 3, 0x01, 0xF4, 0, 3]))
    read_sn = modbus(bytes([9, 3, 0x01, 0xFE, 0, 5]))
    load = bytes([1]) + struct.pack("<6h", 5, -3, -20, 10, 0, -10)
    modbus_session = device_rx(read_fw + read_sn) + load + tick(10) + device_rx(read_ft)
    write("ft300_device", "modbus-reads", modbus_session)
    stream = device_rx(FC16_START) + tick(10) * 5 + device_rx(b"\xff" * 50) + device_rx(read_ft)
    write("ft300_device", "stream-and-jam", load + stream)
    write("ft300_device", "exceptions", device_rx(modbus(bytes([9, 3, 0, 0, 0, 1])) + modbus(bytes([9, 6, 0, 1, 0, 1]))))


def client_tick(ms):
    """The FT 300 client target's tick: op (ms / 4) << 3."""
    return bytes([(ms // 4) << 3])


def client_bytes(data):
    """The FT 300 client target's rx: op ((n - 1) << 3) | 3, n <= 32."""
    out = b""
    for i in range(0, len(data), 32):
        chunk = data[i : i + 32]
        out += bytes([((len(chunk) - 1) << 3) | 3]) + chunk
    return out


def ft300_client():
    # Config 1: tare over 1 frame, 10 ms of silence after the jam.
    probe = fc03_reply([0x4654])  # "FT"
    firmware = fc03_reply([0x4654, 0x5303, 0x0002])  # "FTS-3.0.2"
    serial = fc03_reply([0x4654, 0x5300, 1234, 0])  # "FTS-1234"
    frames = b"".join(stream_frame([10 * k, -5, -1000 - k, 1, 2, 3]) for k in range(4))
    session = (
        bytes([1])
        + client_tick(0)
        + client_tick(20)
        + client_bytes(probe)
        + client_bytes(firmware)
        + client_bytes(serial)
        + client_bytes(FC16_ECHO)
    )
    for k in range(4):
        session += client_tick(8) + client_bytes(frames[16 * k : 16 * k + 16])
    write("ft300_client", "startup-and-stream", session)
    # Echo lost: the first stream frame starts the session.
    lost = bytes([1]) + client_tick(0) + client_tick(20) + client_bytes(probe + firmware + serial)
    write("ft300_client", "echo-lost", lost + client_bytes(frames[:32]))
    write("ft300_client", "not-an-ft300", bytes([2]) + client_tick(0) + client_tick(20) + client_bytes(fc03_reply([0x4154])))


# --- NETCANOEM -------------------------------------------------------------------------------


def nc(opcode, data=b""):
    """A frame on the board's block: op 3, selector opcode | len << 4, data."""
    data = bytes(data)
    return bytes([3, opcode | (len(data) << 4)]) + data


def netcanoem_device():
    requests = (
        nc(0x0)
        + b"".join(nc(0x2, [row]) for row in range(6))
        + nc(0x5)
        + nc(0x6, [0])
        + nc(0x7)
        + nc(0x8)
        + nc(0x9, [3])
        + nc(0xF)
        + nc(0xE, [0])
    )
    load = bytes([1, 10, 0xF6, 0x80, 1, 2, 3])
    write("netcanoem_device", "every-request", requests + load + tick(1) + nc(0x0))
    reset = nc(0xD, [0x21]) + nc(0xC) + nc(0x0) + tick(12.75) + tick(12.75) + nc(0x0)
    write("netcanoem_device", "base-id-and-reset", reset)
    write("netcanoem_device", "bad-requests", nc(0x2, [6]) + nc(0x1) + nc(0xA) + nc(0x0, [1]) + bytes([2, 0x02, 0x00, 0x02]))


def netcanoem_client():
    # Selector 9: tare over 1 reading, tare at start, 2 READ_SG in flight.
    s = bytes([9]) + tick(1)
    for row in range(6):
        coeffs = [1000.0 if col == row else 0.0 for col in range(6)]
        for part in range(3):
            s += nc(0x2 + part, struct.pack(">ff", coeffs[2 * part], coeffs[2 * part + 1]))
    s += nc(0x7, struct.pack(">II", 1000000, 1000000))
    s += nc(0x8, [2, 3])
    s += nc(0xF, [5, 4, 0, 1])
    s += nc(0x5, b"FT12345\x00")
    for k in range(3):
        s += tick(1) + nc(0x0, struct.pack(">Hhhh", 0, 100 * k, -50, 2000)) + nc(0x1, struct.pack(">hhh", 7, -7, 0))
    write("netcanoem_client", "startup-tare-samples", s)
    write("netcanoem_client", "singular-matrix", bytes([9]) + tick(1) + nc(0x2, bytes(8)) * 3)


# --- the arm ---------------------------------------------------------------------------------


def arm_cmd(offset, payload6, byte6):
    """An arm command frame with its CRC computed by the target: op 2, selector, 7 bytes."""
    return bytes([2, offset]) + bytes(payload6) + bytes([byte6])


def twist_pair(counter, v, w, tool=True):
    lin = arm_cmd(0x00, struct.pack("<3h", *v), counter | ((1 if tool else 0) << 4))
    ang = arm_cmd(0x01, struct.pack("<3h", *w), counter)
    return lin + ang


def arm_device():
    s = b""
    for k in range(20):
        s += twist_pair(k % 16, (0, 0, 100), (0, 0, 0)) + tick(10)
    control = arm_cmd(0x04, [4, 0, 0, 0, 0, 0], 0) + arm_cmd(0x04, [2, 0, 0, 0, 0, 0], 1)
    s += control + tick(10) + arm_cmd(0x04, [1, 0, 0, 0, 0, 0], 2) + tick(10)
    write("arm_device", "twists-stop-disable-enable", s)
    bad = arm_cmd(0x80, [1, 0, 0, 0, 0, 0], 0) + arm_cmd(0x00, [0, 0, 0, 0, 0, 0x80], 0xC0)
    bad += bytes([1, 0x80]) + struct.pack("<H", 0x100) + bytes(8)  # bad CRC
    write("arm_device", "refused-frames", bad + twist_pair(3, (0, 0, 0), (0, 0, 0)) + twist_pair(3, (1, 1, 1), (0, 0, 0)) + tick(12.75))


def status_report(counter, mode=1):
    """The seven status frames of one report, for the arm client target (op 15, offset, 7 bytes)."""
    frames = [
        bytes([mode, 0, 0, 0, 0, 0]),
        struct.pack("<3H", 27000, 18000, 9000),
        struct.pack("<3H", 18000, 18000, 0),
        struct.pack("<3h", 0, 100, -100),
        struct.pack("<3h", 0, 0, 5),
        struct.pack("<3h", 1000, -2000, 3000),
        struct.pack("<3h", 31416, 0, -15708),
    ]
    return b"".join(bytes([15, k]) + f + bytes([counter]) for k, f in enumerate(frames))


def arm_client():
    twist = bytes([3]) + struct.pack("<6h", 0, 0, 100, 0, 0, 0) + bytes([7])
    s = bytes([0]) + status_report(0, mode=0) + tick(1)
    for k in range(1, 6):
        s += twist + tick(10) + status_report(k)
    s += bytes([7]) + tick(1)  # command zero: stop at once
    s += bytes([11, 3]) + tick(1)  # clear-fault request
    write("arm_client", "reports-and-twists", s)
    write("arm_client", "torn-report", bytes([2]) + status_report(1)[:30] + status_report(2) + tick(12.75))


def rig_frames():
    # Descend at 30 mm/s in the tool frame (the surface is 20 mm below) and poll the sensor.
    s = b""
    for k in range(90):
        s += twist_pair(k % 16, (0, 0, 300), (0, 0, 0)) + tick(10) + nc(0x0)
    write("rig_frames", "descend-to-contact", s)
    write("rig_frames", "foreign-and-bad", bytes([1, 0x81, 1, 2, 3, 4]) + bytes([1, 0x00, 0x00, 0x03]) + nc(0x2, [9]) + tick(12.75))


def scenario_toml():
    for path in sorted(SCENARIOS.glob("*.toml")):
        write("scenario_toml", path.stem, path.read_bytes())
    write("scenario_toml", "minimal", b'name = "minimal"\n')


if __name__ == "__main__":
    slcan()
    cannelloni()
    ft300_stream()
    ft300_device()
    ft300_client()
    netcanoem_device()
    netcanoem_client()
    arm_device()
    arm_client()
    rig_frames()
    scenario_toml()
