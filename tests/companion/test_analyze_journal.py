"""``uav-vlc analyze`` on journals with bad values (issue 21, row 12): each bad record is
skipped and counted, said in one line naming the value, never a traceback; the good
records are still analysed (their figures computed by hand below)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from companion.analyze import analyze

ROOT = Path(__file__).resolve().parents[2]
P_TOT_W = (100.0, 110.0, 120.0, 130.0)  # the good records' power: mean 115 W


def _good(i: int) -> dict:
    return {"slot": i, "slots_left": 4 - i, "t_s": 10.0 + i, "x_m": 0.0, "y_m": 1.0 * i, "z_m": 10.0,
            "mode": "OFFBOARD", "n_active": 3, "allocator": "greedy", "fallback": "", "feasible": True,
            "p_tot_w": P_TOT_W[i], "p_prop_w": P_TOT_W[i] - 20.0, "p_led_w": 19.0, "p_cir_w": 1.0,
            "sum_rate_bit_s_hz": 2.0, "rates_bit_s_hz": [1.0, 1.0], "max_speed_m_s": 1.0 + i,
            "max_accel_m_s2": 0.5, "in_box": True, "user_pos_m": [1.0, 1.0, 0.0, 2.0, 2.0, 0.0]}


def _line(rec: dict) -> str:
    return json.dumps(rec)


def _flight(d: Path, bad_lines: list[str], torn: str = "") -> Path:
    """Four good slot records with the bad lines between them (and a torn last line)."""
    d.mkdir(parents=True, exist_ok=True)
    lines = [_line(_good(0)), *bad_lines[:1], _line(_good(1)), _line(_good(2)), *bad_lines[1:], _line(_good(3))]
    (d / "slots.jsonl").write_text("\n".join(lines) + "\n" + torn)
    (d / "events.jsonl").write_text(_line({"event": "start", "speedup": 1.0, "lockstep": False}) + "\n"
                                    + _line({"event": "landed", "home_error_m": 0.25}) + "\n")
    return d


class _Run:
    def __init__(self, returncode: int, stdout: str, stderr: str) -> None:
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


@pytest.fixture
def analyze_cli(capsys):
    """`uav-vlc analyze DIR --no-plots` in-process (an exception would fail the test as a
    traceback would); test_many_bad_records... runs the real command line."""
    from companion.cli import main

    def run(d: Path) -> _Run:
        capsys.readouterr()
        code = main(["analyze", str(d), "--no-plots"])
        out = capsys.readouterr()
        return _Run(code, out.out, out.err)

    return run


def _analyze_cli(d: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion", "analyze", str(d), "--no-plots"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)


BAD = [  # (journal line, what the message must name)
    ('{"slot": 1e999, "x_m": 0, "y_m": 0, "z_m": 10}', "slot = inf"),
    ('{"slot": null, "x_m": 0, "y_m": 0, "z_m": 10}', "slot = null"),
    ('{"slot": "3", "x_m": 0, "y_m": 0, "z_m": 10}', 'slot = "3"'),
    ('{"slot": NaN, "x_m": 0, "y_m": 0, "z_m": 10}', "slot = nan"),
    ('{"slot": -1, "x_m": 0, "y_m": 0, "z_m": 10}', "slot = -1"),
    ('{"slot": 2.5, "x_m": 0, "y_m": 0, "z_m": 10}', "slot = 2.5"),
    ('{"slot": 1' + "0" * 30 + ', "x_m": 0, "y_m": 0, "z_m": 10}', "slot = 1000"),  # no hang counting slots
    ('{"slot": 1, "slots_left": 1e999, "x_m": 0, "y_m": 0, "z_m": 10}', "slots_left = inf"),
    ('{"slot": 1, "x_m": "12", "y_m": 0, "z_m": 10}', 'x_m = "12"'),
    ('{"slot": 1, "x_m": 0, "y_m": 0, "z_m": 10, "p_tot_w": -Infinity}', "p_tot_w = -inf"),
    ('{"slot": 1, "x_m": 0, "y_m": 0, "z_m": 10, "feasible": "yes"}', 'feasible = "yes"'),
    ('{"slot": 1, "x_m": 0, "y_m": 0, "z_m": 10, "rates_bit_s_hz": [1, "a"]}', "rates_bit_s_hz"),
    ('{"slot": 1, "x_m": 0, "y_m": 0, "z_m": 10, "user_pos_m": [1, 2]}', "user_pos_m has 2 values"),
    ('{"x_m": 0, "y_m": 0, "z_m": 10}', "no slot"),
    ("[1, 2, 3]", "not a JSON object"),
    ('{"slot": ' + "9" * 5000 + "}", "not readable"),  # beyond the int parser's 4300 digits
    ("[" * 5000 + "]" * 5000, "not readable"),  # nesting beyond the parser
]


@pytest.mark.parametrize(("line", "named"), BAD, ids=[n for _, n in BAD])
def test_a_bad_slot_record_is_skipped_named_and_the_rest_analysed(analyze_cli, tmp_path, line, named):
    d = _flight(tmp_path / "f", [line])
    r = analyze_cli(d)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    err = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(err) == 1 and err[0].startswith("uav-vlc analyze: slots.jsonl: 1 bad record skipped (line 2: ")
    assert named in err[0], err[0]
    s = json.loads((d / "summary.json").read_text())
    assert s["slots"] == 4 and s["mission_complete"] is True  # slots 0..3 of 4, all good ones
    assert s["mean_power_w"] == pytest.approx(sum(P_TOT_W) / 4)  # 115 W, the good records only
    assert s["max_speed_m_s"] == 4.0 and s["home_error_m"] == 0.25
    assert s["skipped_records"]["slots.jsonl"]["count"] == 1


def test_many_bad_records_and_a_torn_last_line_in_one_line(tmp_path):
    d = _flight(tmp_path / "f", [line for line, _ in BAD[:6]], torn='{"slot": 4, "x_m": 0.0, "y_')
    r = _analyze_cli(d)
    assert r.returncode == 0, r.stderr
    err = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(err) == 1 and "slots.jsonl: 7 bad records skipped (line 2: slot = inf; " in err[0]
    assert err[0].endswith("+4 more)"), err[0]
    s = json.loads((d / "summary.json").read_text())
    assert s["slots"] == 4 and s["skipped_records"]["slots.jsonl"]["count"] == 7
    last = analyze(_flight(tmp_path / "g", [], torn='{"slot": 4, "x_m'), plots=False)
    assert last["skipped_records"]["slots.jsonl"]["first"] == ["line 5: torn (the file ends inside it)"]


def test_only_bad_records_is_no_flight_one_line_exit_2(analyze_cli, tmp_path):
    d = tmp_path / "f"
    d.mkdir()
    (d / "slots.jsonl").write_text('{"slot": 1e999}\n{"slot": null}\n')
    r = analyze_cli(d)
    err = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 2 and len(err) == 1 and "holds no flight" in err[0]
    assert "slots.jsonl: 2 bad records skipped" in err[0] and "Traceback" not in r.stderr
    assert not (d / "summary.json").exists()


@pytest.mark.parametrize(("event", "named"), [
    ('{"event": "start", "speedup": "fast"}', 'speedup = "fast"'),
    ('{"event": "start", "speedup": -2}', "speedup = -2"),
    ('{"event": "start", "lockstep": "no"}', 'lockstep = "no"'),
    ('{"event": "landed", "home_error_m": "far"}', 'home_error_m = "far"'),
    ('{"event": 5}', "event = 5"),
])
def test_a_bad_event_is_skipped_and_named(analyze_cli, tmp_path, event, named):
    d = _flight(tmp_path / "f", [])
    (d / "events.jsonl").write_text(event + "\n" + _line({"event": "landed", "home_error_m": 0.25}) + "\n")
    r = analyze_cli(d)
    err = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 0 and len(err) == 1, r.stderr
    assert err[0].startswith("uav-vlc analyze: events.jsonl: 1 bad record skipped (line 1: ") and named in err[0]
    assert json.loads((d / "summary.json").read_text())["home_error_m"] == 0.25


@pytest.mark.parametrize("content", [b"\xff\xfe not utf-8", b"[1, 2]", b'{"slots": 3', b""])
def test_an_unreadable_old_summary_is_regenerated(analyze_cli, tmp_path, content):
    d = _flight(tmp_path / "f", [])
    (d / "summary.json").write_bytes(content)
    r = analyze_cli(d)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert json.loads((d / "summary.json").read_text())["slots"] == 4


def test_bad_values_in_the_parquet_file_are_skipped_too(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    d = _flight(tmp_path / "f", [])
    rows = [_good(i) for i in range(4)]
    rows[1] = {**rows[1], "slot": None}
    rows[2] = {**rows[2], "x_m": float("nan")}
    rows[3] = {**rows[3], "planner_ms": float("nan")}  # a value it has not got, as the companion writes it
    pq.write_table(pa.Table.from_pylist(rows), d / "slots.parquet")
    s = analyze(d, plots=False)
    assert s["slots"] == 2 and s["skipped_records"]["slots.parquet"] == {
        "count": 2, "first": ["row 2: slot = null", "row 3: x_m = nan"]}
    (d / "slots.parquet").write_bytes(b"PAR1 not really")  # unreadable: the journal is read instead
    assert analyze(d, plots=False)["slots"] == 4


def test_an_unreadable_flight_file_is_one_line(analyze_cli, tmp_path):
    # (a directory where the journal should be: unreadable for root too, unlike mode 000)
    d = _flight(tmp_path / "f", [])
    (d / "slots.jsonl").unlink()
    (d / "slots.jsonl").mkdir()
    r = analyze_cli(d)
    err = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 2 and len(err) == 1, r.stderr
    assert err[0].startswith("uav-vlc analyze: cannot use ") and "slots.jsonl" in err[0], err[0]


def test_a_full_disk_under_analyze_keeps_the_old_summary_whole(analyze_cli, tmp_path, monkeypatch):
    from .disk import FullDisk, on_first_write_to

    d = _flight(tmp_path / "f", [])
    (d / "summary.json").write_text('{"slots": 4, "policy": "greedy"}\n')
    FullDisk(d, on_first_write_to(".summary.json.tmp")).install(monkeypatch)
    r = analyze_cli(d)
    err = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 1, r.stderr
    assert err[-1] == "uav-vlc analyze: not written: summary.json (the disk is full)"
    assert (d / "summary.json").read_text() == '{"slots": 4, "policy": "greedy"}\n'
