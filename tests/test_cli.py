import subprocess
import sys

from companion.cli import main


def test_help_lists_the_program(capsys):
    try:
        main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert "uav-vlc" in out


def test_console_entry_runs_as_module():
    r = subprocess.run([sys.executable, "-m", "companion", "--version"], capture_output=True, text=True)
    assert r.returncode == 0
    assert "0.1.0" in r.stdout


# ----------------------------------------------------------------------------- issue 15: command defects
import json  # noqa: E402

import pytest  # noqa: E402

from companion.analyze import mission_state, report_lines  # noqa: E402


def _one_line_error(capsys, argv, flag):
    """Run ``uav-vlc argv``: exit 2, one line on stderr that names ``flag``, no traceback."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, (argv, err)
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert flag in err and "Traceback" not in err, err
    assert "mission." not in err, f"names a config key, not the flag: {err}"
    return err


@pytest.mark.parametrize(("argv", "flag", "why"), [
    (["demo", "--leds", "0"], "--leds", "at least 1"),  # 0 used to fly the default 10 LEDs
    (["demo", "--users", "0"], "--users", "at least 1"),
    (["demo", "--slots", "-5"], "--slots", "at least 1"),
    (["demo", "--speedup", "-1"], "--speedup", "positive"),
    (["demo", "--speedup", "nan"], "--speedup", "positive"),
    (["demo", "--speedup", "inf"], "--speedup", "positive"),
    (["fly", "--connect", "udpin://127.0.0.1:1", "--speedup", "0"], "--speedup", "positive"),
    (["demo", "--policy", "no-such-allocator"], "--policy", "neither a policy file"),
])
def test_bad_flag_values_are_one_line_errors(capsys, tmp_path, monkeypatch, argv, flag, why):
    monkeypatch.chdir(tmp_path)
    err = _one_line_error(capsys, argv, flag)
    assert why in err
    assert list(tmp_path.iterdir()) == [], "a refused command wrote files"


def test_unwritable_out_is_a_one_line_error(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    for cmd in (["demo"], ["fly", "--connect", "udpin://127.0.0.1:1"], ["analyze", str(tmp_path)]):
        err = _one_line_error(capsys, [*cmd, "--out", "afile/sub"], "--out")
        assert "not a directory" in err
        err = _one_line_error(capsys, [*cmd, "--out", "afile"], "--out")
        assert "not a directory" in err


def test_text_file_as_policy_says_it_is_not_a_policy_file(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "notes.txt").write_text("hello\n")
    for cmd in (["demo"], ["fly", "--connect", "udpin://127.0.0.1:1"]):
        err = _one_line_error(capsys, [*cmd, "--policy", "notes.txt"], "--policy")
        assert "is not a policy file" in err and "KeyError" not in err


def test_fly_help_shows_speedup(capsys):
    with pytest.raises(SystemExit):
        main(["fly", "--help"])
    assert "--speedup X" in capsys.readouterr().out


def test_missing_optional_package_is_one_line(capsys, monkeypatch):
    """A command of an extra that is not installed (torch on the flight install) says which
    extra to install, exit 2."""
    import vlc.alloc.train as train

    def no_torch(args):
        raise ModuleNotFoundError("No module named 'torch'", name="torch")

    monkeypatch.setattr(train, "run", no_torch)
    assert main(["train", "--algo", "sac"]) == 2
    err = capsys.readouterr().err
    assert err == "uav-vlc train: needs torch, which is not installed (pip install 'uav-vlc[train]')\n"


def test_analyze_refuses_a_non_log_and_writes_nothing(capsys, tmp_path):
    d = tmp_path / "repo"
    d.mkdir()
    (d / "README.md").write_text("# a project\n\nnot a flight log\n")
    before = sorted(p.name for p in d.iterdir())
    _one_line_error(capsys, ["analyze", str(d / "README.md")], "README.md")
    _one_line_error(capsys, ["analyze", str(d)], "holds no flight")
    assert sorted(p.name for p in d.iterdir()) == before


def _slot(i, n):
    return {"slot": i, "slots_left": n - i, "x_m": 0.0, "y_m": 0.0, "z_m": 10.0, "mode": "OFFBOARD",
            "n_active": 5, "allocator": "greedy", "feasible": True, "p_tot_w": 180.0,
            "sum_rate_bit_s_hz": 2.0, "p_prop_w": 170.0, "p_led_w": 9.0, "p_cir_w": 1.0}


def test_mission_state_from_the_journals():
    # 3 slots announced (slot 0 has 3 left), all flown: complete; the landed event's error
    slots = [_slot(i, 3) for i in range(3)]
    ev = [{"event": "start"}, {"event": "landed", "home_error_m": 0.42, "disarmed": True}]
    assert mission_state(slots, ev) == {"mission_complete": True, "home_error_m": 0.42}
    # slot 1 missing: not complete
    assert mission_state([slots[0], slots[2]], [])["mission_complete"] is False


def _tlog(path, end_ned):
    """A tlog by hand: PX4 heartbeats (armed, then disarmed) and two LOCAL_POSITION_NED."""
    from pymavlink.dialects.v20 import common as mavlink2

    from companion.tlog import TlogWriter

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    with TlogWriter(path) as w:
        for t, armed, ned in ((0, True, (0.0, 0.0, -10.0)), (1, False, end_ned)):
            hb = mav.heartbeat_encode(2, 12, 1 | (128 if armed else 0), 0, 4)
            w.write(hb.pack(mav), t_us=t * 1_000_000)
            lp = mav.local_position_ned_encode(t * 1000, *ned, 0.0, 0.0, 0.0)
            w.write(lp.pack(mav), t_us=t * 1_000_000 + 1)


def test_analyze_without_parquet_or_summary_reports_mission_state(capsys, tmp_path):
    d = tmp_path / "flight"
    d.mkdir()
    (d / "slots.jsonl").write_text("".join(json.dumps(_slot(i, 3)) + "\n" for i in range(3)))
    (d / "events.jsonl").write_text(json.dumps({"event": "landed", "home_error_m": 0.42}) + "\n")
    assert main(["analyze", str(d), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "mission complete   yes" in out and "home error         0.42 m" in out
    s = json.loads((d / "summary.json").read_text())
    assert s["mission_complete"] is True and s["home_error_m"] == 0.42
    # a tlog alone: the home error is the distance of the last position from home,
    # here NED (3, 4, 0) -> 5.00 m; whether every slot was flown is not in a tlog
    only = tmp_path / "only"
    only.mkdir()
    _tlog(only / "flight.tlog", (3.0, 4.0, 0.0))
    assert main(["analyze", str(only / "flight.tlog"), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "home error         5.00 m" in out and "mission complete   unknown" in out


def test_report_rounds_its_figures():
    s = {"slots": 60, "mission_complete": True, "home_error_m": 0.123456789,
         "feasible_slot_fraction": 0.216666666, "mean_sum_rate_bit_s_hz": 2.718281828,
         "mean_power_w": 182.65668302562864, "mean_p_battery_w": 190.0449, "energy_efficiency_bit_j_hz": 0.0148813,
         "max_speed_m_s": 3.9264212716189175, "max_accel_m_s2": float("nan")}
    assert report_lines(s) == [
        "slots flown        60", "mission complete   yes", "home error         0.12 m",
        "feasible slots     21.7%", "mean sum rate      2.718 bit/s/Hz", "mean power         182.7 W",
        "measured power     190.0 W", "energy efficiency  0.0149 bit/J/Hz", "max speed          3.93 m/s", "max acceleration   unknown"]
