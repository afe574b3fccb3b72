"""MQTT telemetry against a real mosquitto broker (started by the fixture)."""

import asyncio
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import aiomqtt
import pytest

from companion.config import MqttConfig
from companion.mqtt import MqttTelemetry

pytestmark = pytest.mark.mqtt


async def _collect(port, topic, n, timeout=10.0):
    got = []
    async with aiomqtt.Client("127.0.0.1", port, identifier=f"test-{time.monotonic_ns()}") as c:
        await c.subscribe(topic, qos=1)
        async with asyncio.timeout(timeout):
            async for m in c.messages:
                got.append((str(m.topic), m.payload, m.retain))
                if len(got) >= n:
                    break
    return got


async def _retained(port, topic, timeout=5.0):
    return (await _collect(port, topic, 1, timeout))[0]


async def test_state_slot_and_retained_status(broker):
    cfg = MqttConfig(enabled=True, port=broker.port, qos=1)
    tel = MqttTelemetry(cfg, sysid=7)
    task = asyncio.create_task(tel.run())
    sub = asyncio.create_task(_collect(broker.port, "uavvlc/7/+", 3))
    await asyncio.sleep(0.3)
    tel.publish("state", {"pos_enu_m": [1.0, 2.0, 15.0], "mode": "OFFBOARD"})
    tel.publish("slot", {"slot": 3, "sum_rate_bit_s_hz": float("nan")})
    got = await sub
    topics = {t: json.loads(p) if p not in (b"online", b"offline") else p for t, p, _ in got}
    assert topics["uavvlc/7/status"] == b"online"
    assert topics["uavvlc/7/state"]["pos_enu_m"] == [1.0, 2.0, 15.0]
    assert topics["uavvlc/7/slot"]["sum_rate_bit_s_hz"] is None  # NaN is not valid JSON: sent as null
    _t, p, retain = await _retained(broker.port, "uavvlc/7/status")
    assert p == b"online" and retain
    await tel.close()
    task.cancel()
    _t, p, retain = await _retained(broker.port, "uavvlc/7/status")
    assert p == b"offline" and retain


async def test_last_will_marks_a_killed_companion_offline(broker, tmp_path):
    script = textwrap.dedent(f"""
        import asyncio
        from companion.config import MqttConfig
        from companion.mqtt import MqttTelemetry
        async def main():
            tel = MqttTelemetry(MqttConfig(enabled=True, port={broker.port}), sysid=9)
            t = asyncio.create_task(tel.run())
            while not tel.published and not tel.connected:
                await asyncio.sleep(0.05)
            print("up", flush=True)
            await t
        asyncio.run(main())
    """)
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, cwd=os.getcwd())
    try:
        assert p.stdout.readline().strip() == b"up"
        await asyncio.sleep(0.3)
        assert (await _retained(broker.port, "uavvlc/9/status"))[1] == b"online"
        os.kill(p.pid, signal.SIGKILL)
        p.wait(5)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if (await _retained(broker.port, "uavvlc/9/status"))[1] == b"offline":
                break
            await asyncio.sleep(0.2)
        assert (await _retained(broker.port, "uavvlc/9/status"))[1] == b"offline"
    finally:
        if p.poll() is None:
            p.kill()


async def test_broker_outage_never_blocks_and_recovers(broker_factory):
    b = broker_factory
    cfg = MqttConfig(enabled=True, port=b.port, queue_size=50, reconnect_backoff_min_s=0.1,
                     reconnect_backoff_max_s=0.2)
    tel = MqttTelemetry(cfg, sysid=3)
    task = asyncio.create_task(tel.run())
    await asyncio.sleep(0.3)  # a few failed connects
    t0 = time.perf_counter()
    for i in range(500):
        tel.publish("state", {"i": i})
    dt = time.perf_counter() - t0
    assert dt < 0.5  # 500 non-blocking calls; a blocking publish would wait for the broker
    assert tel.dropped == 450 and tel.stats()["queued"] == 50  # bounded: oldest dropped
    assert tel.connect_failures >= 1 and not tel.connected
    b.start()
    deadline = time.monotonic() + 15
    while (tel.stats()["queued"] or not tel.connected) and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
    # reconnected by itself and sent the 50 queued (newest) messages
    assert tel.connected and tel.stats()["queued"] == 0 and tel.published == 50
    sub = asyncio.create_task(_collect(b.port, "uavvlc/3/state", 1, timeout=15))
    await asyncio.sleep(0.3)
    tel.publish("state", {"i": 500})
    got = await sub
    assert json.loads(got[0][1])["i"] == 500
    task.cancel()
