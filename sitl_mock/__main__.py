"""``python -m sitl_mock``: run the mock autopilot."""

import sys

# The mock never needs torch, but vlc._backend imports it when it can (about 2 s of start-up
# on this machine). In this stand-alone process only, make that import fail fast; vlc's
# physics is written to work without torch.
if "torch" not in sys.modules:
    sys.modules["torch"] = None  # type: ignore[assignment]

from sitl_mock.cli import main

sys.exit(main())
