"""The companion process: MAVLink link, slot loop, setpoint stream, LEDs, telemetry."""

__version__ = "0.1.0"
