"""LED drivers and the serial frame."""

import asyncio
import os
import pty

import numpy as np
import pytest

from companion.errors import LedError
from companion.leds import (
    LedCommand,
    NullLedDriver,
    SerialLedDriver,
    SimulationLedDriver,
    crc16_ccitt,
    decode_frame,
    encode_frame,
)


def test_crc_check_value():
    # CRC-16/CCITT-FALSE published check value for "123456789"
    assert crc16_ccitt(b"123456789") == 0x29B1


def _cmd(rng, n=10, k=4):
    mask = np.zeros(n, bool)
    mask[[0, 3, 7]] = True
    w = rng.normal(scale=0.05, size=(n, k)) * mask[:, None]
    return LedCommand(mask, 0.5, w)


def test_frame_layout_and_round_trip(rng):
    cmd = _cmd(rng)
    f = encode_frame(cmd, seq=300)
    # 2 sync + 5 header + ceil(10/8)=2 mask + 4 I_DC + 4*10*4 W + 2 CRC
    assert len(f) == 2 + 5 + 2 + 4 + 160 + 2
    assert f[:2] == b"\xa5\x5a" and f[3] == 300 % 256 and f[4] == 10 and f[5] == 4
    assert f[7] == 0b10001001 and f[8] == 0  # LEDs 0, 3, 7 in the first mask byte
    seq, back = decode_frame(f)
    assert seq == 44
    np.testing.assert_array_equal(back.led_mask, cmd.led_mask)
    assert back.i_dc_a == pytest.approx(0.5, abs=1e-6)
    np.testing.assert_allclose(back.precoder_a, cmd.precoder_a, rtol=1e-6)  # float32
    bad = bytearray(f)
    bad[20] ^= 0xFF
    with pytest.raises(LedError, match="CRC"):
        decode_frame(bytes(bad))


def test_bad_commands_are_refused():
    with pytest.raises(LedError):
        LedCommand(np.ones(3, bool), 0.5, np.zeros((4, 2)))
    with pytest.raises(LedError):
        LedCommand(np.ones(2, bool), float("nan"), np.zeros((2, 2)))
    with pytest.raises(LedError):
        LedCommand(np.ones(2, bool), 0.5, np.full((2, 2), np.inf))


async def test_drivers(rng):
    sim, null = SimulationLedDriver(), NullLedDriver()
    cmd = _cmd(rng)
    await sim.apply(cmd)
    await null.apply(cmd)
    assert sim.current is cmd and sim.applied == 1 and null.applied == 1


async def test_serial_driver_writes_frames_to_a_pty(rng):
    master, slave = pty.openpty()
    try:
        drv = SerialLedDriver(os.ttyname(slave), 115200)
        cmds = [_cmd(rng), LedCommand.off(10, 4)]
        for c in cmds:
            await drv.apply(c)
        await asyncio.sleep(0.05)
        data = os.read(master, 4096)
        n = len(encode_frame(cmds[0], 0))
        s0, c0 = decode_frame(data[:n])
        s1, c1 = decode_frame(data[n:2 * n])
        assert (s0, s1) == (0, 1) and c1.all_off and not c1.led_mask.any()
        np.testing.assert_allclose(c0.precoder_a, cmds[0].precoder_a, rtol=1e-6)
        drv.close()
    finally:
        os.close(master)
        os.close(slave)
