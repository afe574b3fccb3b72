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
