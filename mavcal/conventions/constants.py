"""Constants without numpy, for the modules that must stay light (the option schema behind `mavcal --help`)."""

#: Standard gravity, the g of MAVLink's mg units (ArduPilot's GRAVITY_MSS).
G0 = 9.80665
