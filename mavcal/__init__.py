"""mavcal: rig calibration of autopilot IMUs over MAVLink."""

__version__ = "0.1.0"
