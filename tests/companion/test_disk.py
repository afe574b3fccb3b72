"""A full, read-only or failing disk under the companion's logs (issue 21, rows 11 and 12).

Unit tests with ENOSPC injected where the companion writes (tests/companion/disk.py: a
model of the free space behind ``os.write``), so each is deterministic; flights with the
disk filling mid-mission (injected, in-process) and on a real 256 KiB file system
(``uav-vlc fly`` as its own process, when the test may mount one), each asserting the
vehicle's final state from its own telemetry and that what the companion says of its
journals is what the files hold.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.app import write_closing_files, write_summary
from companion.errors import ConfigError
from companion.outputs import RESERVE_BYTES, atomic_write, logs_line, logs_report, prepare_log_dir
from companion.records import Journal, iter_journal, read_journal
from companion.tlog import TlogWriter, read_tlog

from .disk import FullDisk, after_writes, on_first_write_to

ROOT = Path(__file__).resolve().parents[2]
ENOSPC_TEXT = os.strerror(errno.ENOSPC)


# --- journals and the tlog: whole records only, counted ----------------------------------
def test_a_journal_cut_mid_record_holds_whole_records_and_counts_them(tmp_path, monkeypatch):
    # the 4th record finds 40 bytes free: a short write, then ENOSPC (as ext4 and tmpfs do)
    disk = FullDisk(tmp_path, after_writes("slots.jsonl", 3), free=40).install(monkeypatch)
    j = Journal(tmp_path / "slots.jsonl")
    seen = []
    j.on_failure = lambda name, err: seen.append((name, err))
    for i in range(6):
        j.write({"slot": i, "pad": "x" * 60})
    j.close()
    assert disk.full and disk.refused >= 1
    text = (tmp_path / "slots.jsonl").read_bytes()
    # without the cut-back the file would end in 40 bytes of record 4 (a torn line)
    assert text.endswith(b"\n") and text.count(b"\n") == 3
    assert [r["slot"] for r in read_journal(tmp_path / "slots.jsonl")] == [0, 1, 2]
    assert all(rec is not None for _, rec, _ in iter_journal(tmp_path / "slots.jsonl"))
    assert (j.count, j.offered) == (3, 6)
    assert seen == [("slots.jsonl", f"OSError: {ENOSPC_TEXT}")]  # once, not per record
    entry = logs_report({"slots.jsonl": (j, None)})["slots.jsonl"]
    assert entry["records"] == 3 and entry["of"] == 6 and entry["complete"] is False
    assert entry["reason"] == "the disk is full"


def test_the_tlog_on_a_full_disk_holds_whole_packets_and_counts_them(tmp_path, monkeypatch):
    FullDisk(tmp_path, after_writes("flight.tlog", 5), free=17).install(monkeypatch)
    w = TlogWriter(tmp_path / "flight.tlog", flush_interval_s=0.0)  # every packet written at once
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    for i in range(9):
        w.write(bytes(mav.heartbeat_encode(2, 12, 0, i, 4).pack(mav)), 10**15 + i)
    w.close()
    assert (w.records_on_disk, w.records) == (5, 9)
    got = list(read_tlog(tmp_path / "flight.tlog"))
    assert [m.custom_mode for _, m in got] == [0, 1, 2, 3, 4]
    size = (tmp_path / "flight.tlog").stat().st_size
    assert size == 5 * len(bytes(mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav))) + 5 * 8  # no torn tail
    assert logs_report({"flight.tlog": (w, None)})["flight.tlog"]["records"] == 5


def test_a_tlog_batch_cut_by_a_full_disk_keeps_the_packets_that_fit(tmp_path, monkeypatch):
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    pkts = [bytes(mav.heartbeat_encode(2, 12, 0, i, 4).pack(mav)) for i in range(9)]
    rec = 8 + len(pkts[0])
    # one flush of all nine (at close); the disk has room for 3.5 of them
    FullDisk(tmp_path, lambda path, n: True, free=int(3.5 * rec)).install(monkeypatch)
    w = TlogWriter(tmp_path / "flight.tlog", flush_interval_s=3600.0)
    for i, p in enumerate(pkts):
        w.write(p, 10**15 + i)
    w.close()
    assert (w.records_on_disk, w.records) == (3, 9) and w.error
    assert (tmp_path / "flight.tlog").stat().st_size == 3 * rec
    assert [m.custom_mode for _, m in read_tlog(tmp_path / "flight.tlog")] == [0, 1, 2]


# --- atomic writes ---------------------------------------------------------------------
def test_an_atomic_write_is_all_or_nothing_whatever_the_disk_leaves(tmp_path, monkeypatch):
    target = tmp_path / "summary.json"
    target.write_text('{"old": true}\n')
    data = json.dumps({"k": list(range(300))}).encode()
    for free in (0, 1, 100, len(data) // 2, len(data) - 1):  # the disk fills at every point
        disk = FullDisk(tmp_path, on_first_write_to(".summary.json.tmp"), free=free)
        with monkeypatch.context() as m:
            disk.install(m)
            with pytest.raises(OSError) as e:
                atomic_write(target, data)
        assert e.value.errno == errno.ENOSPC, free
        assert target.read_text() == '{"old": true}\n', free  # the old file, whole
        assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"], free  # no temporary left
    atomic_write(target, data)
    assert target.read_bytes() == data


def test_a_signal_during_a_write_leaves_the_old_file_whole(tmp_path, monkeypatch):
    # an exception out of the write (KeyboardInterrupt: Ctrl-C in `uav-vlc analyze`) is like a
    # failure: the target keeps its old content, the temporary file is removed
    target = tmp_path / "summary.json"
    target.write_text("old\n")

    def interrupted(fd, data):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "write", interrupted)
    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, b"new\n" * 1000)
    monkeypatch.undo()
    assert target.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["summary.json"]


def test_summary_on_a_full_disk_is_never_left_empty_and_is_said_once(tmp_path, monkeypatch, caplog):
    # (before: summary.json was opened with truncation and written: a 0-byte file remained)
    FullDisk(tmp_path, on_first_write_to(".summary.json.tmp")).install(monkeypatch)
    s = {"mission_complete": True, "x": float("nan")}
    assert write_summary(tmp_path, s) is None
    assert not (tmp_path / "summary.json").exists() and list(tmp_path.iterdir()) == []
    assert s["log_failures"] == {"summary.json": f"OSError: {ENOSPC_TEXT}"}
    assert not [r for r in caplog.records if r.exc_info or r.levelno >= 30]  # said once, below
    assert logs_line(s) == "summary.json not written: the disk is full"


def test_the_closing_files_each_fail_alone_and_the_summary_says_which(tmp_path, monkeypatch, caplog):
    # the plots fail (a full disk under matplotlib, a bug in one plot): summary.json is still
    # written, after the reserve is released, and names them
    from companion import plots as plots_mod

    def full(path, *a, **k):
        raise OSError(errno.ENOSPC, ENOSPC_TEXT)

    def bug(path, *a, **k):
        raise ValueError("a plotting bug")

    monkeypatch.setattr(plots_mod, "plot_trajectory", full)
    monkeypatch.setattr(plots_mod, "plot_power", bug)
    reserve = prepare_log_dir(tmp_path)
    assert (tmp_path / ".reserve").stat().st_size == RESERVE_BYTES
    slots = [{"slot": i, "x_m": 0.0, "y_m": 0.0, "z_m": 10.0, "rates_bit_s_hz": [0.5, 0.6]} for i in range(3)]
    s: dict = {"mission_complete": True}
    write_closing_files(tmp_path, s, reserve=reserve,
                        plots=lambda failures: plots_mod.plot_flight(tmp_path, slots, np.zeros((0, 3)), 0.5, failures))
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["log_failures"] == {"trajectory_3d.png": f"OSError: {ENOSPC_TEXT}",
                                       "power.png": "ValueError: a plotting bug"}
    assert (tmp_path / "rates.png").read_bytes()[:4] == b"\x89PNG"  # the next plot was drawn
    assert not (tmp_path / ".reserve").exists()
    assert not [r for r in caplog.records if r.exc_info]  # no traceback
    assert sorted(logs_line(on_disk).split("; ")) == ["power.png not written: a plotting bug",
                                                      "trajectory_3d.png not written: the disk is full"]


# --- the log directory, before anything is armed ----------------------------------------
@contextlib.contextmanager
def _mounted(path: Path, options: str):
    """A tmpfs mounted at ``path`` (root only; else the test is skipped)."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small file system needs root (mount -t tmpfs)")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True,
                       text=True, timeout=30)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=30)


def test_a_file_where_the_log_directory_should_be_is_one_line(tmp_path):
    (tmp_path / "flights").write_text("")
    with pytest.raises(ConfigError) as e:
        prepare_log_dir(tmp_path / "flights" / "20261222-101010", "log.dir")
    msg = str(e.value)
    assert msg.startswith("log.dir: cannot write into ") and "flights/20261222-101010" in msg
    assert "a part of the path is not a directory" in msg and "\n" not in msg


def test_a_read_only_log_directory_is_found_before_anything_runs(tmp_path):
    ro = tmp_path / "ro"
    if os.geteuid() == 0:  # root writes through permission bits: a read-only file system
        ctx = _mounted(ro, "ro,size=64k")
    else:
        ro.mkdir()
        ro.chmod(0o555)
        ctx = contextlib.nullcontext(ro)
    with ctx:
        with pytest.raises(ConfigError) as e:
            prepare_log_dir(ro / "flight-1", "log.dir")
        assert ("the file system is read-only" if os.geteuid() == 0 else "permission denied") in str(e.value)


def test_a_full_log_directory_is_found_before_anything_runs(tmp_path):
    with _mounted(tmp_path / "small", "size=32k") as d:
        with pytest.raises(ConfigError) as e:
            prepare_log_dir(d / "flight-1")
        assert "the disk is full (less than 64 KiB free)" in str(e.value)
        assert not (d / "flight-1" / ".reserve").exists()


@pytest.mark.parametrize("case", ["file", "read-only"])
def test_fly_refuses_an_unwritable_log_dir_in_one_line_with_exit_2(tmp_path, case):
    if case == "file":
        (tmp_path / "logs").write_text("")
        ctx = contextlib.nullcontext(tmp_path / "logs")
    elif os.geteuid() == 0:
        ctx = _mounted(tmp_path / "logs", "ro,size=64k")
    else:
        (tmp_path / "logs").mkdir()
        (tmp_path / "logs").chmod(0o555)
        ctx = contextlib.nullcontext(tmp_path / "logs")
    with ctx as logs:
        cfg = tmp_path / "c.toml"
        cfg.write_text(f'[link]\nurl = "udpin://127.0.0.1:14999"\n[log]\ndir = "{logs}"\n')
        r = subprocess.run([sys.executable, "-m", "companion", "fly", "--config", str(cfg)],
                           capture_output=True, text=True, cwd=ROOT, timeout=60)
    lines = [x for x in (r.stdout + r.stderr).splitlines() if x.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stdout + r.stderr
    assert lines[0].startswith("uav-vlc fly: log.dir: cannot write into ") and str(logs) in lines[0]


# --- flights ------------------------------------------------------------------------------
def _check_what_the_logs_hold(out: Path, s: dict, n_slots: int) -> None:
    """summary.json (whole, valid) says what each log holds, and the files hold just that."""
    on_disk = json.loads((out / "summary.json").read_text())
    logs = on_disk["logs"]
    assert len(read_journal(out / "slots.jsonl")) == logs["slots.jsonl"]["records"]
    assert logs["slots.jsonl"]["of"] == n_slots
    assert len(read_journal(out / "events.jsonl")) == logs["events.jsonl"]["records"]
    assert sum(1 for _ in read_tlog(out / "flight.tlog")) == logs["flight.tlog"]["records"]
    for name in ("slots.jsonl", "events.jsonl"):  # whole records only
        assert all(rec is not None for _, rec, _ in iter_journal(out / name)), name
    line = logs_line(on_disk)
    for name, e in logs.items():
        if not e["complete"]:
            assert f"{name} holds {e['records']} of {e['of']} " in line, (name, line)


@pytest.mark.integration
@pytest.mark.timeout(150)
async def test_the_disk_fills_mid_mission_the_flight_lands_and_the_summary_says_what_is_kept(
        tmp_path, monkeypatch, caplog):
    from companion.config import load as load_config
    from companion.demo import MockProcess, mock_argv
    from companion.fly import EXIT_OK
    from companion.fly import fly as fly_command

    from .flights import Gcs

    n = 6
    out = tmp_path / "out"
    # from the 4th slot record on, every write of the companion's under out/ finds the disk full
    disk = FullDisk(out, after_writes("slots.jsonl", 3))
    mock = MockProcess(mock_argv("px4", 1.0, "udp", ["--ready-after", "0.5", "--deploy-params", "--lockstep",
                                                    "--mavlink", "udpin://127.0.0.1:0"]), tmp_path / "mock.log")
    gcs = None
    try:
        url = await mock.start("udp")
        gcs = Gcs("udpout://" + [u for u in mock.links if u.startswith("udpin://")][-1].removeprefix("udpin://"),
                  vehicle_clock=True)
        await gcs.open()
        cfg = load_config(None, {"mission": {"n_slots": n, "policy": "greedy", "auto_arm": True},
                                 "link": {"url": url, "lockstep": True}, "log": {"plots": False}})
        with monkeypatch.context() as m:
            disk.install(m)
            code, s = await fly_command(cfg, out, speedup=1.0, quiet=True)
    finally:
        if gcs is not None:
            gcs.close()
        await mock.stop()
    assert disk.full and disk.refused > 0
    # the vehicle, from its own telemetry: disarmed, on the ground, at home
    assert not gcs.state.armed and gcs.state.pos_m[2] < 0.5
    assert float(np.linalg.norm(gcs.state.pos_m - gcs.state.home_enu_m)) < 1.0
    assert code == EXIT_OK and s["mission_complete"] and s["landed_home"] and s["disarmed"]
    # what the companion says is what the files hold: 3 of the 6 slot records, the summary
    # written into the reserve, whole
    _check_what_the_logs_hold(out, s, n)
    assert s["logs"]["slots.jsonl"] == {"records": 3, "of": n, "complete": False,
                                        "error": f"OSError: {ENOSPC_TEXT}", "reason": "the disk is full"}
    assert f"slots.jsonl holds 3 of {n} slot records: the disk is full" in logs_line(s)
    # slots.parquet is written by pyarrow's own I/O, outside the model of the full disk: from
    # the records in memory it holds all six (what the journal could not keep is not lost)
    import pyarrow.parquet as pq

    assert pq.read_table(out / "slots.parquet").num_rows == n
    assert not [r for r in caplog.records if r.exc_info], "a traceback was logged"


@pytest.mark.integration
@pytest.mark.timeout(240)
@pytest.mark.parametrize("size_k", [256])
async def test_a_flight_on_a_small_file_system_lands_and_says_what_its_logs_hold(tmp_path, size_k):
    """`uav-vlc fly` (its own process) with its logs on a real 256 KiB tmpfs: the tlog and the
    journals fill it mid-mission (before: "slots.jsonl is complete" with 16 of 20 records in
    it, a 0-byte summary.json, a traceback)."""
    from .fly_process import fly_process

    n = 20
    with _mounted(tmp_path / "small", f"size={size_k}k") as small:
        out = small / "flight"
        async with fly_process(tmp_path, "px4", slots=n, out=out, plots=True, log_to=tmp_path / "fly.log") as f:
            code = await f.wait_exit(180)
            # the vehicle, from its own telemetry: disarmed, on the ground, at home
            st = f.gcs.state
            assert not st.armed and st.pos_m[2] < 0.5, (st.armed, st.pos_m)
            assert float(np.linalg.norm(st.pos_m - st.home_enu_m)) < 1.0
        text = (tmp_path / "fly.log").read_text(errors="replace")
        assert code == 0, text[-3000:]
        assert "Traceback" not in text, text[-3000:]
        s = json.loads((out / "summary.json").read_text())  # whole (written into the reserve)
        assert s["mission_complete"] is True and s["disarmed"] is True
        logs = s["logs"]
        assert not logs["slots.jsonl"]["complete"] or not logs["flight.tlog"]["complete"], logs  # it did fill
        _check_what_the_logs_hold(out, s, n)
        # the one line on the console says the same, in words
        lines = [x for x in text.splitlines() if x.startswith("uav-vlc fly: logs incomplete: ")]
        assert len(lines) == 1, text[-3000:]
        assert lines[0].removeprefix("uav-vlc fly: logs incomplete: ") == logs_line(s)
        for name, e in logs.items():
            if not e["complete"]:
                assert e["reason"] == "the disk is full", (name, e)
        assert not list(out.glob(".*.tmp-*")) and not (out / ".reserve").exists()


def _whole_png(p: Path) -> bool:
    data = p.read_bytes()
    return data.startswith(b"\x89PNG\r\n\x1a\n") and data.endswith(b"IEND\xaeB`\x82")


@pytest.mark.integration
@pytest.mark.timeout(180)
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
async def test_a_signal_during_the_closing_writes_leaves_no_half_file(tmp_path, sig):
    """The signal arrives while `fly` draws its plots, after the landing. SIGTERM: the
    handlers still hold, every closing file is written and the exit status is the flight's
    (before: the handlers were gone, the process died with the plots half done). SIGKILL:
    whatever exists is whole (each file is renamed into place complete)."""
    import signal as signals

    from .fly_process import fly_process

    async with fly_process(tmp_path, "px4", slots=2, plots=True, log_to=tmp_path / "fly.log") as f:
        async with asyncio.timeout(120):
            while not (list(f.out.glob(".trajectory_3d.png.tmp-*")) or (f.out / "trajectory_3d.png").exists()):
                if f.proc.poll() is not None:
                    break
                await asyncio.sleep(0.01)
        f.proc.send_signal(getattr(signals, sig))
        code = await f.wait_exit(60)
        assert not f.gcs.state.armed  # landed and disarmed before the closing writes
    text = (tmp_path / "fly.log").read_text(errors="replace")
    assert "Traceback" not in text, text[-3000:]
    pngs = ("trajectory_3d.png", "power.png", "rates.png")
    if sig == "SIGTERM":
        assert code == 0, text[-3000:]
        assert json.loads((f.out / "summary.json").read_text())["mission_complete"] is True
        assert all(_whole_png(f.out / n) for n in pngs)
    else:
        assert code == -9
        for n in pngs:
            assert not (f.out / n).exists() or _whole_png(f.out / n), n
        if (f.out / "summary.json").exists():
            json.loads((f.out / "summary.json").read_text())
    assert not list(f.out.glob(".*.tmp-*")) or sig == "SIGKILL"  # (a killed writer leaves its temporary file)
