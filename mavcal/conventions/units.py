"""MAVLink wire units and their SI equivalents; conversions happen only at the bridge's edge."""

from __future__ import annotations

from mavcal.conventions.frames import G0

MG = G0 / 1000.0  #: one milli-g in m/s² (RAW_IMU / SCALED_IMU xacc)
MRAD_S = 1e-3  #: one mrad/s in rad/s (SCALED_IMU xgyro)
MGAUSS = 1e-3  #: one milligauss in gauss (SCALED_IMU xmag)
US = 1e-6  #: one microsecond in s (time_usec)
MS = 1e-3  #: one millisecond in s (time_boot_ms)

#: Sample step (SI) of each int16 IMU field; the firmware truncates toward zero to it.
INT16_QUANTUM = {"acc": MG, "gyro": MRAD_S, "mag": MGAUSS}
