"""MQTT telemetry against a real mosquitto broker (started by the fixture)."""

import asyncio
import getpass
import inspect
import json
import logging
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


@pytest.mark.parametrize(("change", "why", "said"), [
    ({"password": "wrong"}, "bad password", "Not authorized"),
    ({"tls_cert_file": "", "tls_key_file": ""}, "no client certificate", "CERTIFICATE_REQUIRED"),
    ({"tls_ca_file": "OTHER"}, "broker certificate not from the trusted CA", "CERTIFICATE_VERIFY_FAILED"),
    ({"tls": False, "tls_ca_file": "", "tls_cert_file": "", "tls_key_file": ""}, "plaintext client on the TLS port",
     "Connection reset by peer"),
])
async def test_tls_refusals_never_connect_and_never_raise(tls_broker, tmp_path, change, why, said, caplog):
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
    # each failed attempt is one line of the companion's, without a traceback
    warned = [r for r in caplog.records if r.levelno >= logging.WARNING]
    ours = [r for r in warned if r.name == "companion.mqtt"]
    assert ours and len(ours) == len(warned), [(r.name, r.getMessage()) for r in warned]
    assert all(r.exc_info is None and "\n" not in r.getMessage() for r in ours), why
    assert all("unavailable or lost" in r.getMessage() or "failed" in r.getMessage() for r in ours)
    assert said in ours[0].getMessage(), ours[0].getMessage()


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


# --- persistent session and QoS 1: an outage loses nothing the broker can keep -------------
class FlakyLink:
    """A TCP hop between the companion and the broker (loopback) that a test can break:
    ``cut()`` closes every connection and refuses new ones (a dead network), ``blackhole()``
    eats every byte both ways while the connections stay open (a radio gone silent),
    ``restore()`` forwards again."""

    def __init__(self, broker_port: int) -> None:
        self.broker_port = broker_port
        self.mode = "forward"
        self.port = 0
        self._writers: list[asyncio.StreamWriter] = []
        self._server: asyncio.Server | None = None

    async def start(self) -> int:
        self._server = await asyncio.start_server(self._client, "127.0.0.1", 0)
        self.port = self._server.sockets[0].getsockname()[1]
        return self.port

    async def _client(self, reader, writer) -> None:
        if self.mode != "forward":
            writer.close()
            return
        try:
            b_reader, b_writer = await asyncio.open_connection("127.0.0.1", self.broker_port)
        except OSError:
            writer.close()
            return
        self._writers += [writer, b_writer]
        await asyncio.gather(self._pipe(reader, b_writer), self._pipe(b_reader, writer), return_exceptions=True)

    async def _pipe(self, reader, writer) -> None:
        try:
            while data := await reader.read(65536):
                if self.mode == "forward":
                    writer.write(data)
                    await writer.drain()
        finally:
            writer.close()

    def cut(self) -> None:
        self.mode = "refuse"
        for w in self._writers:
            w.close()
        self._writers.clear()

    def blackhole(self) -> None:
        self.mode = "blackhole"

    def restore(self) -> None:
        self.mode = "forward"

    def close(self) -> None:
        self.cut()
        if self._server is not None:
            self._server.close()


def _fast(port, **kw):
    return MqttConfig(enabled=True, port=port, reconnect_backoff_min_s=0.1, reconnect_backoff_max_s=0.2, **kw)


async def test_reports_sent_while_the_companion_is_cut_off_are_delivered_by_the_broker(broker):
    # (before: a clean session; the broker dropped the subscription with the connection and
    # every report of the outage was lost: 0 of 20)
    from companion.users import ReportStore
    from vlc.params import profile

    link = FlakyLink(broker.port)
    await link.start()
    store = ReportStore(profile("physical"), max_age_s=60.0)
    tel = MqttTelemetry(_fast(link.port), sysid=11, on_report=store.ingest)
    task = asyncio.create_task(tel.run())
    try:
        assert await _until(lambda: tel.connected)
        await asyncio.sleep(0.3)  # subscribed
        link.cut()
        assert await _until(lambda: not tel.connected)
        async with aiomqtt.Client("127.0.0.1", broker.port, identifier="user-phone") as user:
            for i in range(20):
                report = {"user": i % 2, "t": time.time(), "pos_m": [float(i), 0.0, 0.0]}
                await user.publish("uavvlc/11/reports", json.dumps(report), qos=1)
        await asyncio.sleep(0.3)
        assert store.accepted == 0  # nothing reached the companion while cut off
        link.restore()
        assert await _until(lambda: store.accepted == 20, 10.0), (store.stats(), tel.stats())
        assert tel.connects >= 2 and store.latest[1].pos_m[0] == 19.0  # in order: the last one last
    finally:
        task.cancel()
        link.close()


async def test_telemetry_written_into_a_dying_connection_is_sent_again(broker):
    # The connection goes silent (every byte eaten), then breaks. QoS 1: a message leaves the
    # companion's queue only when the broker has acknowledged it, so what was written into
    # the silent connection is sent again on the next one. (Before, QoS 0: the ten were
    # "published" into the dead connection and lost.)
    link = FlakyLink(broker.port)
    await link.start()
    tel = MqttTelemetry(_fast(link.port), sysid=12)
    task = asyncio.create_task(tel.run())
    seen: list[int] = []
    try:
        assert await _until(lambda: tel.connected)
        subscribed = asyncio.Event()
        watcher = asyncio.create_task(_collect_until(
            broker.port, "uavvlc/12/slot", lambda got: json.loads(got[-1][1])["slot"] == 9, subscribed, 30))
        await asyncio.wait_for(subscribed.wait(), 10)
        link.blackhole()
        for i in range(10):
            tel.publish("slot", {"slot": i})
        await asyncio.sleep(1.0)  # written into the silent connection, no acknowledgement
        link.cut()
        link.restore()
        seen = [json.loads(p)["slot"] for _, p, _ in await watcher]
        # the subscriber can have the last one before its PUBACK is back at the companion
        await _until(lambda: tel.stats()["queued"] == 0)
    finally:
        task.cancel()
        link.close()
    assert sorted(set(seen)) == list(range(10)), seen  # every one (a repeat is allowed, a loss not)
    assert tel.dropped == 0 and tel.stats()["queued"] == 0


async def test_a_retained_report_is_someone_elses_old_message_and_refused(broker):
    from companion.users import ReportStore
    from vlc.params import profile

    async with aiomqtt.Client("127.0.0.1", broker.port) as other:  # e.g. left by another flight
        await other.publish("uavvlc/13/reports", json.dumps({"user": 0, "t": time.time(), "pos_m": [5, 5, 0]}),
                            qos=1, retain=True)
    store = ReportStore(profile("physical"))
    tel = MqttTelemetry(_fast(broker.port), sysid=13, on_report=store.ingest)
    task = asyncio.create_task(tel.run())
    try:
        assert await _until(lambda: tel.reports_retained == 1), tel.stats()
        assert store.accepted == 0 and not store.latest
        async with aiomqtt.Client("127.0.0.1", broker.port) as user:
            await user.publish("uavvlc/13/reports", json.dumps({"user": 0, "t": time.time(), "pos_m": [1, 2, 0]}),
                               qos=1)
        assert await _until(lambda: store.accepted == 1)
        assert store.latest[0].pos_m.tolist() == [1.0, 2.0, 0.0]
    finally:
        task.cancel()


async def test_a_tls_client_on_a_plaintext_port_is_one_line_and_never_connects(broker, tmp_path, caplog):
    if shutil.which("openssl") is None:
        pytest.skip("needs openssl")
    _make_pki(tmp_path)
    tel = MqttTelemetry(_fast(broker.port, tls=True, tls_ca_file=str(tmp_path / "ca.pem")), sysid=14)
    task = asyncio.create_task(tel.run())
    try:
        assert await _until(lambda: tel.connect_failures >= 2, 15.0)
        assert not tel.connected and not task.done()
    finally:
        task.cancel()
    warned = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert warned and all(r.name == "companion.mqtt" and r.exc_info is None for r in warned), \
        [(r.name, r.getMessage()) for r in warned]


async def test_a_huge_report_is_dropped_on_arrival_and_counted(broker):
    # a 2 MB payload cannot be a report (4 KiB at most): it never queues up in memory
    from companion.users import ReportStore
    from vlc.params import profile

    store = ReportStore(profile("physical"))
    tel = MqttTelemetry(_fast(broker.port), sysid=15, on_report=store.ingest)
    task = asyncio.create_task(tel.run())
    try:
        assert await _until(lambda: tel.connected)
        await asyncio.sleep(0.3)  # subscribed
        async with aiomqtt.Client("127.0.0.1", broker.port) as peer:
            await peer.publish("uavvlc/15/reports", b"{" + b" " * 2_000_000 + b"}", qos=1)
            await peer.publish("uavvlc/15/reports", json.dumps({"user": 0, "t": time.time(), "pos_m": [1, 2, 0]}),
                               qos=1)
        assert await _until(lambda: store.accepted == 1), (tel.stats(), store.stats())
        assert tel.stats()["reports_oversize"] == 1 and tel.reports_received == 1
    finally:
        task.cancel()
