"""``uav-vlc``: one command line for every part of the project.

Each subcommand lives in the module that owns it; that module defines
``add_arguments(parser)`` and ``run(args) -> int`` and keeps heavy imports (torch,
casadi) inside ``run`` so that ``uav-vlc --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

from companion import __version__

# the extra that brings each optional top-level package (pyproject.toml)
EXTRA_OF = {
    "torch": "train", "gymnasium": "train", "tensorboard": "train", "tqdm": "train",
    "scipy": "experiments", "cvxpy": "experiments", "clarabel": "experiments",
    "matplotlib": "analysis", "pyarrow": "analysis",
    "mavsdk": "test", "pandas": "test", "polars": "test", "stable_baselines3": "test",
}

# (name, module, one-line help)
SUBCOMMANDS: tuple[tuple[str, str, str], ...] = (
    ("demo", "companion.demo", "fly a whole mission against the bundled mock autopilot"),
    ("fly", "companion.fly", "run the companion against a real autopilot"),
    ("analyze", "companion.analyze", "re-read a flight's logs, regenerate summary and plots"),
    ("view", "companion.view.app", "serve the operator's page of a flight (live or replay; folder or MQTT)"),
    ("adapt", "companion.adapt", "adapt a policy from flown sorties (their transitions.jsonl)"),
    ("sitl", "sitl_mock.cli", "run the mock MAVLink autopilot (PX4 or ArduCopter flavour)"),
    ("train", "vlc.alloc.train", "train a SAC or Meta-SAC allocator"),
    ("convert-policy", "vlc.alloc.convert", "write the torch-free .npz twin of policy files"),
    ("evaluate", "vlc.experiments.evaluate", "evaluate an allocator on held-out tasks"),
    ("reproduce", "vlc.experiments.reproduce", "regenerate the paper's table and figures"),
)


class OneLineParser(argparse.ArgumentParser):
    """argparse with one-line errors: ``uav-vlc demo: argument --slots: ...``, exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


# ----------------------------------------------------------------------------- argument types
# argparse names the flag in its message ("argument --speedup: ..."); these raise
# ArgumentTypeError with what was wrong about the value the user typed.
def positive_float(text: str) -> float:
    """A finite number > 0 (``--speedup``)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return v


def count(minimum: int = 1) -> Callable[[str], int]:
    """An integer >= ``minimum`` (``--leds``, ``--users``, ``--slots``)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {text!r}")
        return v

    parse.__name__ = "count"
    return parse


def out_dir(text: str) -> str:
    """A directory we can create or write into (``--out``); checked before anything runs,
    nothing is created here."""
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} exists and is not a directory")
    q = p if p.exists() else next((a for a in p.absolute().parents if a.exists()), None)
    if q is None or not q.is_dir():
        raise argparse.ArgumentTypeError(f"cannot create {text!r}: {q} is not a directory")
    if not os.access(q, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"cannot write into {text!r}: {q} is not writable")
    return text


def policy_spec(text: str) -> str:
    """A built-in allocator name or an existing policy file (``--policy``); whether the
    policy fits the mission's N and K is checked when it is loaded."""
    from vlc.alloc.policy import BUILTIN, LEARNED, policy_file_kind

    if text in LEARNED + BUILTIN:
        return text
    p = Path(text)
    if not p.exists():
        raise argparse.ArgumentTypeError(f"{text!r} is neither a policy file nor one of "
                                         f"{', '.join(LEARNED + BUILTIN)}")
    if not p.is_file() or not policy_file_kind(p):
        raise argparse.ArgumentTypeError(f"{text!r} is not a policy file (expected a .npz or .pt "
                                         f"written by `uav-vlc train`)")
    return text


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="uav-vlc",
        description="UAV-MIMO-VLC companion: learned LED allocation, trajectory smoothing "
        "and MAVLink flight control for a drone that serves users with light.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name, help_text in SUBCOMMANDS:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                continue  # not built in this checkout
            raise
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(  # plain "WARNING: ..." lines unless -v asks for the details
        level=logging.DEBUG if args.verbose > 1 else logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s" if args.verbose else "%(levelname)s: %(message)s",
    )
    if not getattr(args, "_run", None):
        parser.print_help()
        return 0
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except ModuleNotFoundError as exc:  # an optional part of the package that is not installed
        top = (exc.name or "").split(".")[0]
        if top not in EXTRA_OF:
            raise
        print(f"uav-vlc {args.command}: needs {top}, which is not installed "
              f"(pip install 'uav-vlc[{EXTRA_OF[top]}]')", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
