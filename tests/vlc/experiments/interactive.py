"""Start ``uav-vlc`` as a terminal would for a Ctrl-C test.

A process started with SIGINT ignored (a background job of a non-interactive shell, and so
everything a CI runner may start) or blocked passes that on to every child, and a Python
started so keeps it: Ctrl-C then never reaches the command, which is the command behaving as
POSIX asks, not what the test is about. This launcher gives the command SIGINT as at a
terminal: Python's handler, not blocked.
"""

import signal
import sys

INTERACTIVE = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
               "signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT}); sys.argv = ['uav-vlc', *sys.argv[1:]]; "
               "runpy.run_module('companion.cli', run_name='__main__')")


def uav_vlc_argv(*args: str) -> list[str]:
    """argv of ``uav-vlc ARGS`` through the launcher."""
    return [sys.executable, "-c", INTERACTIVE, *args]


def sigint_state() -> str:
    """How this process holds SIGINT (said by a failing Ctrl-C test)."""
    return (f"SIGINT here: {signal.getsignal(signal.SIGINT)}, "
            f"blocked {signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, [])}")
