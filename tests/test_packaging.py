"""pyproject.toml: the default dependencies are the flight install, the rest are extras,
and what the CLI tells a user to install matches the extras."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from companion.cli import EXTRA_OF

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
# what `uav-vlc fly` imports on the vehicle (companion/, planner/, vlc/ physics, sitl_mock/)
FLIGHT = {"numpy", "casadi", "pymavlink", "aiomqtt"}


def _names(reqs):
    return {re.split(r"[\[<>=!~ ;]", r, maxsplit=1)[0].lower() for r in reqs}


def _extra(name, seen=None):
    """All requirement names of an extra, self-references (uav-vlc[a,b]) expanded."""
    seen = seen or set()
    out = set()
    for r in PROJECT["optional-dependencies"][name]:
        m = re.fullmatch(r"uav-vlc\[([\w,-]+)\]", r)
        if m:
            for e in m.group(1).split(","):
                if e not in seen:
                    seen.add(e)
                    out |= _extra(e, seen)
        else:
            out |= _names([r])
    return out


def test_default_dependencies_are_the_flight_install():
    assert _names(PROJECT["dependencies"]) == FLIGHT


def test_extras_hold_the_research_stack_and_the_tools():
    extras = PROJECT["optional-dependencies"]
    assert {"analysis", "train", "experiments", "test", "dev"} <= set(extras)
    assert {"torch", "gymnasium", "tensorboard"} <= _extra("train")
    assert {"cvxpy", "scipy"} <= _extra("experiments") and "torch" in _extra("experiments")
    assert {"pytest", "mavsdk"} <= _extra("test")  # mavsdk: only the tests talk MAVSDK
    assert {"ruff", "mypy"} <= _extra("dev") and _extra("test") <= _extra("dev")
    # torch pinned to the CPU build scripts/setup.sh installs first
    assert "torch==2.13.0" in extras["train"]


def test_cli_names_the_extra_that_has_the_package():
    for package, extra in EXTRA_OF.items():
        assert package.replace("_", "-") in _extra(extra), (package, extra)
        assert package.replace("_", "-") not in FLIGHT


def test_spdx_license_and_numpy_models_in_the_wheel():
    assert PROJECT["license"] == "MIT"  # SPDX string: no setuptools deprecation warning
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "models/*.npz" in data["vlc"]


def test_the_wheel_ships_the_default_models_and_leaves_the_seed_files():
    """The seed files (``<algo>_<profile>_n<N>_k<K>_s<seed>.*``) are excluded from the wheel
    (scripts/check_wheel.sh checks the built wheel: <= 20 MB, no seed file, the demo flies);
    every seed group has its default copy, which the exclusion keeps."""
    import fnmatch

    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    excl = data["exclude-package-data"]
    # the files reach the wheel by two routes (package data of vlc and of vlc.models): both excluded
    assert [p.removeprefix("models/") for p in excl["vlc"]] == excl["vlc.models"]
    patterns = excl["vlc.models"]
    models = ROOT / "vlc" / "models"
    files = sorted(f.name for f in models.iterdir() if f.suffix in (".pt", ".npz", ".json", ".zip"))
    seeds = [f for f in files if re.search(r"_s\d+\.\w+$", f)]
    defaults = [f for f in files if f not in seeds]
    assert seeds and defaults
    assert all(any(fnmatch.fnmatch(f, p) for p in patterns) for f in seeds)
    assert not any(fnmatch.fnmatch(f, p) for f in defaults for p in patterns)
    for f in seeds:
        assert re.sub(r"_s\d+(\.\w+)$", r"\1", f) in defaults, f  # the default copy of its group


def test_the_views_page_is_package_data():
    """``uav-vlc view`` serves its page from the wheel (scripts/check_wheel.sh fetches it)."""
    from companion.view.server import STATIC

    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert data["companion.view"] == ["static/*"]
    for name, _ctype in STATIC.values():
        assert (ROOT / "companion" / "view" / "static" / name).is_file(), name
    assert "view" in PROJECT["optional-dependencies"]  # uav-vlc[view] (nothing beyond the flight set)
    assert "playwright" in _extra("test")  # the page's tests in a real browser
