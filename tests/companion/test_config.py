"""Config: defaults, the example file, one-line errors naming the key, exit status 2."""

import subprocess
import sys
from pathlib import Path

import pytest

from companion import config as c
from companion.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def test_example_file_lists_every_option_with_its_default():
    text = (ROOT / "examples" / "companion.toml").read_text()
    cfg = c.load(ROOT / "examples" / "companion.toml")
    assert cfg == c.CompanionConfig()
    for section, values in c.to_dict(cfg).items():
        assert f"[{section}]" in text
        for key in values:
            assert f"\n{key} = " in text, f"{section}.{key} missing from examples/companion.toml"


def test_print_config_round_trips():
    cfg = c.CompanionConfig().with_(link={"url": "serial:///dev/ttyAMA0:921600"}, mqtt={"qos": 1})
    assert c.from_dict(__import__("tomllib").loads(cfg.to_toml())) == cfg


@pytest.mark.parametrize(("toml", "needle"), [
    ("[mqtt]\nqos = 5\n", "mqtt.qos"),
    ("[mission]\nsetpoint_rate_hz = 2.0\n", "mission.setpoint_rate_hz"),
    ("[link]\nheartbeat_timeout_s = -1\n", "link.heartbeat_timeout_s"),
    ("[link]\nheartbeat_timeout_s = nan\n", "link.heartbeat_timeout_s"),
    ("[leds]\ndriver = \"laser\"\n", "leds.driver"),
    ("[leds]\ndriver = \"serial\"\n", "leds.serial_port"),
    ("[mission]\nauto_arm = \"yes\"\n", "mission.auto_arm"),
    ("[mission]\nn_slots = 1.5\n", "mission.n_slots"),
    ("[link]\nurll = \"x\"\n", "link.urll"),
    ("[lnk]\nurl = \"x\"\n", "[lnk]"),
    ("[link\n", "not valid TOML"),
    ("[mqtt]\nhost = \"\"\n", "mqtt.host"),
    ("[mqtt]\nhost = \"broker .local\"\n", "mqtt.host"),
    ("[mqtt]\npassword = \"x\"\n", "mqtt.password needs mqtt.username"),
    ("[mqtt]\ntls_ca_file = \"/etc/ca.pem\"\n", "mqtt.tls"),
    ("[mqtt]\nenabled = true\ntls = true\ntls_ca_file = \"/nonexistent/ca.pem\"\n", "mqtt.tls_ca_file"),
])
def test_bad_values_name_the_key(tmp_path, toml, needle):
    f = tmp_path / "bad.toml"
    f.write_text(toml)
    with pytest.raises(ConfigError) as e:
        c.load(f)
    msg = str(e.value)
    assert needle in msg and "\n" not in msg


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config file"):
        c.load(tmp_path / "nope.toml")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "companion", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=60)


def test_cli_bad_config_exits_2_with_one_line(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[mqtt]\nport = 70000\n")
    r = _cli("fly", "--config", str(f), "--print-config")
    assert r.returncode == 2
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "mqtt.port" in lines[0]


def test_cli_bad_url_exits_2():
    r = _cli("fly", "--connect", "carrier-pigeon://loft")
    assert r.returncode == 2 and "carrier-pigeon://loft" in r.stderr


def test_cli_print_config_shows_effective_values():
    r = _cli("fly", "--connect", "serial:///dev/ttyAMA0:921600", "--auto-arm", "--print-config")
    assert r.returncode == 0
    eff = c.from_dict(__import__("tomllib").loads(r.stdout))
    assert eff.link.url == "serial:///dev/ttyAMA0:921600" and eff.mission.auto_arm is True


def test_cli_refuses_an_empty_mqtt_host_in_one_line(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[mqtt]\nenabled = true\nhost = ""\n')
    r = _cli("fly", "--config", str(f), "--connect", "udpin://0.0.0.0:14540")
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "mqtt.host" in lines[0], r.stderr


def test_a_config_file_that_is_not_utf8_is_one_line_naming_the_byte(tmp_path):
    # TOML files are UTF-8 (the TOML specification); before: a UnicodeDecodeError traceback
    f = tmp_path / "latin1.toml"
    f.write_bytes('[link]\nurl = "udpin://0.0.0.0:14540"\n[mqtt]\nusername = "pilote-\u00e9"\n'.encode("latin-1"))
    with pytest.raises(ConfigError) as e:
        c.load(f)
    assert str(e.value) == (f"config file {str(f)!r} is not UTF-8 text: byte 0xe9 on line 4 "
                            f"(TOML files are UTF-8)")
    r = _cli("fly", "--config", str(f))
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "not UTF-8" in lines[0] and "Traceback" not in r.stderr


def test_mqtt_flags_set_their_keys_and_turn_mqtt_on(tmp_path):
    (tmp_path / "pw").write_text("s3cret\n")
    (tmp_path / "ca.pem").write_text("")
    r = _cli("fly", "--connect", "udpin://0.0.0.0:14540", "--mqtt-host", "broker.example.org", "--mqtt-port", "8883",
             "--mqtt-username", "drone-1", "--mqtt-password-file", str(tmp_path / "pw"), "--mqtt-tls",
             "--mqtt-tls-ca-file", str(tmp_path / "ca.pem"), "--print-config")
    assert r.returncode == 0, r.stderr
    eff = c.from_dict(__import__("tomllib").loads(r.stdout)).mqtt
    assert (eff.enabled, eff.host, eff.port, eff.username, eff.tls) == (True, "broker.example.org", 8883, "drone-1", True)
    assert eff.password_file == str(tmp_path / "pw") and eff.tls_ca_file == str(tmp_path / "ca.pem")
    assert "s3cret" not in r.stdout
    bad = _cli("fly", "--connect", "udpin://0.0.0.0:14540", "--mqtt-port", "70000", "--print-config")
    lines = [x for x in bad.stderr.splitlines() if x.strip()]
    assert bad.returncode == 2 and len(lines) == 1 and "mqtt.port" in lines[0]
