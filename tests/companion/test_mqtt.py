"""MQTT telemetry against a real mosquitto broker (started by the fixture)."""

import asyncio
import getpass
import inspect
import json
import os
import shutil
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


async def _collect_until(port, topic, stop, subscribed=None, timeout=10.0):
    """(topic, payload, retain) of the messages on ``topic`` up to the first after which
    ``stop(messages so far)``; sets the event ``subscribed`` once the broker has acknowledged
    the subscription."""
    got = []
    async with aiomqtt.Client("127.0.0.1", port, identifier=f"test-{time.monotonic_ns()}") as c:
        await c.subscribe(topic, qos=1)
        if subscribed is not None:
            subscribed.set()
        async with asyncio.timeout(timeout):
            async for m in c.messages:
                got.append((str(m.topic), m.payload, m.retain))
                if stop(got):
                    break
    return got


async def _collect(port, topic, n, timeout=10.0):
    return await _collect_until(port, topic, lambda got: len(got) >= n, timeout=timeout)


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
    # publish is a plain function (it cannot wait for the broker) that only queues
    assert not inspect.iscoroutinefunction(tel.publish)
    q0 = tel.stats()["queued"]  # what the client itself queued meanwhile (0 or its status message)
    for i in range(500):
        tel.publish("state", {"i": i})
    assert tel.stats()["queued"] == 50 and tel.dropped == q0 + 500 - 50  # bounded: oldest dropped
    assert tel.connect_failures >= 1 and not tel.connected
    b.start()
    deadline = time.monotonic() + 15
    while (tel.stats()["queued"] or not tel.connected) and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
    # reconnected by itself and sent the 50 queued (newest) messages
    assert tel.connected and tel.stats()["queued"] == 0 and tel.published == 50
    # "published" means handed to the socket: the broker may still be routing the tail of the
    # 50 queued messages when a new subscriber arrives, so those may come first (in order)
    subscribed = asyncio.Event()
    sub = asyncio.create_task(_collect_until(b.port, "uavvlc/3/state",
                                             lambda got: json.loads(got[-1][1])["i"] == 500,
                                             subscribed, timeout=15))
    await asyncio.wait_for(subscribed.wait(), 15)
    tel.publish("state", {"i": 500})
    seen = [json.loads(p)["i"] for _, p, _ in await sub]
    assert seen[-1] == 500 and seen == sorted(seen) and all(450 <= i <= 500 for i in seen), seen
    task.cancel()


# --- TLS and passwords, against mosquitto with a CA made here ---------------------------
def _openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _make_pki(d):
    """A test CA, a broker certificate for 127.0.0.1/localhost and a client certificate."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
             "-subj", "/CN=uavvlc test CA", "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=d)
    for name, san in (("server", "subjectAltName=IP:127.0.0.1,DNS:localhost"), ("client", None)):
        _openssl("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN=uavvlc {name}",
                 cwd=d)
        (d / f"{name}.ext").write_text((san + "\n") if san else "basicConstraints=CA:FALSE\n")
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
                 "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext", cwd=d)


@pytest.fixture
def tls_broker(tmp_path):
    from .conftest import MOSQUITTO, Broker

    if MOSQUITTO is None or shutil.which("openssl") is None or shutil.which("mosquitto_passwd") is None:
        pytest.skip("needs mosquitto, mosquitto_passwd and openssl")
    _make_pki(tmp_path)
    subprocess.run(["mosquitto_passwd", "-b", "-c", str(tmp_path / "passwd"), "drone", "s3cret-pw"],
                   check=True, capture_output=True, timeout=30)
    b = Broker(tmp_path)
    b.conf.write_text(
        f"listener {b.port} 127.0.0.1\n"
        f"cafile {tmp_path / 'ca.pem'}\ncertfile {tmp_path / 'server.pem'}\nkeyfile {tmp_path / 'server.key'}\n"
        "require_certificate true\nallow_anonymous false\n"
        # started as root, mosquitto drops to user "mosquitto", who cannot read the keys here
        f"user {getpass.getuser()}\n"
        f"password_file {tmp_path / 'passwd'}\npersistence false\n")
    b.start()
    yield b, tmp_path
    b.stop()


def _tls_cfg(port, d, **kw):
    base = {"enabled": True, "port": port, "tls": True, "tls_ca_file": str(d / "ca.pem"),
            "tls_cert_file": str(d / "client.pem"), "tls_key_file": str(d / "client.key"),
            "username": "drone", "password": "s3cret-pw", "reconnect_backoff_min_s": 0.1,
            "reconnect_backoff_max_s": 0.2}
    base.update(kw)
    return MqttConfig(**base)


async def _until(cond, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
    return cond()


async def test_tls_with_client_certificate_and_password(tls_broker, caplog):
    b, d = tls_broker
    (d / "pw").write_text("s3cret-pw\n")
    cfg = _tls_cfg(b.port, d, password="", password_file=str(d / "pw"))
    tel = MqttTelemetry(cfg, sysid=4)
    task = asyncio.create_task(tel.run())
    sub = MqttTelemetry(_tls_cfg(b.port, d, client_id="watcher"), sysid=4)
    try:
        assert await _until(lambda: tel.connected), tel.stats()
        got = []
        import ssl

        ctx = ssl.create_default_context(cafile=str(d / "ca.pem"))
        ctx.load_cert_chain(str(d / "client.pem"), str(d / "client.key"))
        async with aiomqtt.Client("127.0.0.1", b.port, username="drone", password="s3cret-pw",
                                  tls_context=ctx) as c:
            await c.subscribe("uavvlc/4/state", qos=1)
            tel.publish("state", {"i": 1}, qos=1)
            async with asyncio.timeout(10):
                async for m in c.messages:
                    got.append(json.loads(m.payload))
                    break
        assert got == [{"i": 1}] and tel.published == 1
    finally:
        await tel.close()
        task.cancel()
    assert "s3cret-pw" not in caplog.text and sub.cfg.password == "s3cret-pw"


@pytest.mark.parametrize(("change", "why"), [
    ({"password": "wrong"}, "bad password"),
    ({"tls_cert_file": "", "tls_key_file": ""}, "no client certificate"),
    ({"tls_ca_file": "OTHER"}, "broker certificate not from the trusted CA"),
])
async def test_tls_refusals_never_connect_and_never_raise(tls_broker, tmp_path, change, why):
    b, d = tls_broker
    if change.get("tls_ca_file") == "OTHER":
        other = tmp_path / "other"
        other.mkdir()
        _make_pki(other)
        change = {"tls_ca_file": str(other / "ca.pem")}
    tel = MqttTelemetry(_tls_cfg(b.port, d, **change), sysid=5)
    task = asyncio.create_task(tel.run())
    try:
        # (without a client certificate, TLS 1.3 fails only after the handshake: the 5 s
        # connect timeout of the client ends that attempt)
        assert await _until(lambda: tel.connect_failures >= 1, 15.0), why
        assert not tel.connected and tel.published == 0 and not task.done(), why
    finally:
        task.cancel()


def test_print_config_masks_the_password():
    from companion.config import CompanionConfig

    cfg = CompanionConfig().with_(mqtt={"username": "drone", "password": "s3cret-pw"})
    text = cfg.to_toml()
    assert "s3cret-pw" not in text and "# password = (set, not shown)" in text
    r = subprocess.run([sys.executable, "-m", "companion", "fly", "--print-config", "--config", "/dev/stdin"],
                       input='[mqtt]\nusername = "drone"\npassword = "s3cret-pw"\n', capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and "s3cret-pw" not in r.stdout + r.stderr


async def test_a_hostile_report_flood_is_counted_to_the_last_report(broker):
    # Every report that reaches the companion is accepted or counted by reason: deep nesting
    # (RecursionError in json), integers beyond a float (OverflowError), NaN, garbage, valid.
    from companion.users import ReportStore
    from vlc.params import profile

    params = profile("physical")
    store = ReportStore(params)
    cfg = MqttConfig(enabled=True, port=broker.port, qos=1)
    tel = MqttTelemetry(cfg, sysid=6, on_report=store.ingest)
    task = asyncio.create_task(tel.run())
    now = time.time()
    kinds = [
        b"[" * 2000 + b"]" * 2000,
        b'{"user": 0, "t": ' + b"9" * 400 + b', "pos_m": [0, 0, 0]}',
        b'{"user": 0, "t": %.3f, "pos_m": [1' % now + b"0" * 400 + b', 0, 0]}',
        b'{"user": 0, "t": %.3f, "pos_m": [NaN, 0, 0]}' % now,
        b"\xff\xfe garbage",
        b'{"user": ' + b"7" * 1000 + b', "t": 1}',
        json.dumps({"user": 0, "t": now, "pos_m": [1.0, 2.0, 0.0]}).encode(),
    ]
    n = 40 * len(kinds)
    try:
        assert await _until(lambda: tel.connected)
        await asyncio.sleep(0.3)  # subscribed
        async with aiomqtt.Client("127.0.0.1", broker.port) as c:
            for i in range(n):
                await c.publish("uavvlc/6/reports", kinds[i % len(kinds)], qos=1)
        assert await _until(lambda: tel.reports_received >= n, 20.0), tel.stats()
    finally:
        task.cancel()
    s = store.stats()
    assert s["accepted"] + s["dropped_total"] + tel.stats()["reports_failed"] == n, (s, tel.stats())
    assert tel.stats()["reports_failed"] == 0, s
    assert s["dropped"]["too_deep"] == 40 and s["dropped"]["out_of_range"] >= 80, s
