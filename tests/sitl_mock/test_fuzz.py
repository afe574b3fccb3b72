"""Fuzz: >= 10 000 random and mutated frames must not break the mock; afterwards it still
heart-beats and answers a valid client on another link (UDP)."""

from __future__ import annotations

import random
import socket
import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock import MockAutopilot, MockConfig
from tests.sitl_mock.conftest import MemClient

N_FRAMES = 12_000
FLOATS = [float("nan"), float("inf"), -float("inf"), 1e38, -1e38, 0.0, 1.0, -5.0, 1e6, 3.4e38]


def _rand_float(rng: random.Random) -> float:
    return rng.choice(FLOATS) if rng.random() < 0.5 else rng.uniform(-1e4, 1e4)


def _valid_frame(rng: random.Random, enc: mavlink.MAVLink) -> bytes:
    kind = rng.randrange(6)
    f = lambda: _rand_float(rng)  # noqa: E731
    if kind == 0:  # setpoints with absurd values (NaN, inf, huge), random masks and frames
        m = mavlink.MAVLink_set_position_target_local_ned_message(
            rng.randrange(1 << 32), rng.choice([0, 1, 7]), rng.choice([0, 1]), rng.randrange(25),
            rng.randrange(1 << 16), f(), f(), f(), f(), f(), f(), f(), f(), f(), f(), f())
    elif kind == 1:
        m = mavlink.MAVLink_set_position_target_global_int_message(
            0, 1, 1, rng.randrange(25), rng.randrange(1 << 16), rng.randrange(-(1 << 31), 1 << 31),
            rng.randrange(-(1 << 31), 1 << 31), f(), f(), f(), f(), f(), f(), f(), f(), f())
    elif kind == 2:  # commands: known and unknown ids, NaN/inf params
        cmd = rng.choice([16, 20, 21, 22, 176, 178, 400, 511, 512, 520, rng.randrange(1 << 16)])
        m = mavlink.MAVLink_command_long_message(1, 1, cmd, rng.randrange(256), f(), f(), f(), f(), f(), f(), f())
    elif kind == 3:
        m = mavlink.MAVLink_command_int_message(1, 1, rng.randrange(20), rng.randrange(1 << 16), 0, 0,
                                                f(), f(), f(), f(), rng.randrange(-(1 << 31), 1 << 31),
                                                rng.randrange(-(1 << 31), 1 << 31), f())
    elif kind == 4:
        name = bytes(rng.randrange(256) for _ in range(rng.randrange(17)))
        m = mavlink.MAVLink_param_set_message(1, 1, name, f(), rng.randrange(256))
    else:
        m = mavlink.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", rng.randrange(-32768, 32768))
    return bytes(m.pack(enc))


def _frames(rng: random.Random) -> list[bytes]:
    enc = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    out: list[bytes] = []
    for _ in range(N_FRAMES):
        good = _valid_frame(rng, enc)
        kind = rng.randrange(8)
        if kind == 0:
            out.append(good)  # valid frame, absurd content
        elif kind == 1:  # bad CRC / flipped bits
            b = bytearray(good)
            for _ in range(rng.randrange(1, 4)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            out.append(bytes(b))
        elif kind == 2:  # truncated
            out.append(good[: rng.randrange(1, len(good))])
        elif kind == 3:  # oversized: header says 255 bytes, random payload, junk CRC
            out.append(bytes([0xFD, 255, 0, 0, rng.randrange(256), 200, 1, 0, 0, 0])
                       + bytes(rng.randrange(256) for _ in range(rng.randrange(200, 600))))
        elif kind == 4:  # wrong / unknown message ids with a plausible frame
            msgid = rng.randrange(1 << 24)
            payload = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
            hdr = bytes([0xFD, len(payload), 0, 0, rng.randrange(256), 200, 1]) + struct.pack("<I", msgid)[:3]
            out.append(hdr + payload + bytes([rng.randrange(256), rng.randrange(256)]))
        elif kind == 5:  # random garbage
            out.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
        elif kind == 6:  # bad incompat flags / fake signature bit
            b = bytearray(good)
            b[2] = rng.choice([1, 2, 0x80, 0xFF])
            out.append(bytes(b) + bytes(13))
        else:  # several frames glued together, one corrupted in the middle
            bad = bytearray(_valid_frame(rng, enc))
            bad[len(bad) // 2] ^= 0xFF
            out.append(good + bytes(bad) + _valid_frame(rng, enc))
    return out


async def test_fuzz_does_not_break_the_mock() -> None:
    cfg = MockConfig(flavor="px4", links=("memory", "udpin://127.0.0.1:0"), step_mode=True, ready_after_s=1.0)
    mock = MockAutopilot(cfg)
    await mock.start()
    try:
        mem = MemClient(mock, mock.links[0])
        udp_port = int(mock.link_urls[1].rsplit(":", 1)[1])
        frames = _frames(random.Random(20261213))
        assert len(frames) >= 10_000
        for i, frame in enumerate(frames):
            mem.link.feed(frame)
            if i % 200 == 0:
                mock.step(0.02)
        mem.link.drain()
        c = mock.counters
        assert c["rx_bad"] > 1000 and c["rx_packets"] > 1000 and c["bad_setpoints"] > 100
        assert c["handler_errors"] == 0, "a frame raised inside a handler"

        # a valid client on UDP: gets heartbeats and an answer
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        dec = mavlink.MAVLink(None)
        dec.robust_parsing = True
        try:
            sock.sendto(enc.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(enc), ("127.0.0.1", udp_port))
            await mock.advance(0.2)
            t0 = mock.sim_time_s
            await mock.advance(3.0)
            sock.sendto(enc.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0).pack(enc),
                        ("127.0.0.1", udp_port))
            await mock.advance(0.2)
            got = []
            while True:
                try:
                    data = sock.recv(65536)
                except BlockingIOError:
                    break
                got += [m for m in dec.parse_buffer(data) or [] if m.get_msgId() >= 0]
        finally:
            sock.close()
        hbs = [m for m in got if m.get_type() == "HEARTBEAT"]
        assert len(hbs) >= 3, f"only {len(hbs)} heartbeats in {mock.sim_time_s - t0:.1f} s after the fuzz"
        acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.target_system == 255]
        assert acks and acks[-1].result == mavlink.MAV_RESULT_ACCEPTED
        assert any(m.get_type() == "AUTOPILOT_VERSION" for m in got)
    finally:
        await mock.stop()
