"""A mock MAVLink autopilot (PX4 and ArduCopter personalities) that closes the loop for tests."""
