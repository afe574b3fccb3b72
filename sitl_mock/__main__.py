"""``python -m sitl_mock``: run the mock autopilot."""

import sys

from sitl_mock.cli import main

sys.exit(main())
