"""A mock MAVLink autopilot (PX4 and ArduCopter personalities) that closes the loop for tests.

Library use::

    from sitl_mock import MockAutopilot, MockConfig
    async with MockAutopilot(MockConfig(flavor="px4", links=("udpout://127.0.0.1:14540",))) as mock:
        ...

Program: ``python -m sitl_mock --help`` or ``uav-vlc sitl --help`` (docs/sitl_mock.md).
"""

from sitl_mock.autopilot import (
    DEFAULT_HOME,
    DEFAULT_LINKS,
    Faults,
    MockAutopilot,
    MockConfig,
    MockError,
)
from sitl_mock.modes import Behaviour, Flavor, Mode, px4_custom_mode
from sitl_mock.parameters import ParamError
from sitl_mock.transport import LinkError, MemoryLink

__all__ = [
    "DEFAULT_HOME", "DEFAULT_LINKS", "Behaviour", "Faults", "Flavor", "LinkError", "MemoryLink",
    "MockAutopilot", "MockConfig", "MockError", "Mode", "ParamError", "px4_custom_mode",
]
