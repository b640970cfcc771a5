"""Decoding of the IMU and attitude messages into arrays, in SI, per message type and instance.

This is the one decoding path: the live recorder and the .tlog replay both feed it messages with a
host receive time. The int16 messages (RAW_IMU, SCALED_IMU*) truncate toward zero to 1 mg, 1 mrad/s
and 1 mG (ardupilot_observed.md), which each Series states as its ``quantum``.
"""

from __future__ import annotations

import math
import threading

import numpy as np
from scipy.spatial.transform import Rotation

from mavcal.conventions.units import INT16_QUANTUM, MG, MGAUSS, MRAD_S, MS, US
from mavcal.errors import InputError
from mavcal.samples import Series

SENSORS = ("acc", "gyro", "mag")
_REAL32 = 9  #: MAV_PARAM_TYPE_REAL32: a float parameter reads the same in either wire encoding
IMU_MESSAGES = ("HIGHRES_IMU", "RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")
ATTITUDE_MESSAGES = ("ATTITUDE", "ATTITUDE_QUATERNION")
_SCALED_INSTANCE = {"SCALED_IMU": 0, "SCALED_IMU2": 1, "SCALED_IMU3": 2}
#: a field above this many gauss is ArduPilot's HIGHRES_IMU unit bug (µG sent as G, ardupilot_observed.md)
_HIGHRES_MAG_BUG_GAUSS = 1e3


def _highres(msg) -> tuple[int, float, tuple[float, ...], int]:
    updated = msg.fields_updated or 0x1FF  # 0: a sender that does not fill the bitmap
    mag_scale = 1.0
    if abs(msg.xmag) + abs(msg.ymag) + abs(msg.zmag) > _HIGHRES_MAG_BUG_GAUSS:
        mag_scale = 1e-6
    values = (msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro,
              msg.xmag * mag_scale, msg.ymag * mag_scale, msg.zmag * mag_scale)  # fmt: skip
    valid = sum(bit for bit, mask in ((1, 0x7), (2, 0x38), (4, 0x1C0)) if updated & mask == mask)
    return getattr(msg, "id", 0), msg.time_usec * US, values, valid


def _int16(msg, t_fc: float, instance: int) -> tuple[int, float, tuple[float, ...], int]:
    values = (msg.xacc * MG, msg.yacc * MG, msg.zacc * MG,
              msg.xgyro * MRAD_S, msg.ygyro * MRAD_S, msg.zgyro * MRAD_S,
              msg.xmag * MGAUSS, msg.ymag * MGAUSS, msg.zmag * MGAUSS)  # fmt: skip
    # an accel or compass reading exactly (0, 0, 0) is not there (ArduPilot's SCALED_IMU3 with two
    # IMUs) or not started (compass fields in the first seconds after boot). A gyro at rest does
    # read (0, 0, 0) once truncated, so it goes with its IMU's accel.
    imu = 3 if any(values[0:3]) else 0
    valid = imu | (4 if any(values[6:9]) else 0)
    return instance, t_fc, values, valid


def decode_imu(msg) -> tuple[int, float, tuple[float, ...], int] | None:
    """(instance, t_fc s, 9 values acc|gyro|mag in SI, valid bits acc=1 gyro=2 mag=4), or None."""
    mtype = msg.get_type()
    if mtype == "HIGHRES_IMU":
        return _highres(msg)
    if mtype == "RAW_IMU":
        return _int16(msg, msg.time_usec * US, getattr(msg, "id", 0))
    if mtype in _SCALED_INSTANCE:
        return _int16(msg, msg.time_boot_ms * MS, _SCALED_INSTANCE[mtype])
    return None


class _Table:
    """Append-only rows of floats, grown in chunks (cheap to append from the receiver thread)."""

    def __init__(self, width: int) -> None:
        self._data = np.empty((1024, width))
        self.n = 0

    def append(self, row: tuple[float, ...]) -> None:
        if self.n == len(self._data):
            self._data = np.concatenate([self._data, np.empty_like(self._data)])
        self._data[self.n] = row
        self.n += 1

    def view(self) -> np.ndarray:
        return self._data[: self.n].copy()


class SampleStore:
    """Samples per (message type, instance): columns t_fc, t_host, 9 sensor values, valid bits.

    ``sources`` are the IMU messages a sensor's series may come from, most preferred first: the ones
    whose correction the caller can undo (the firmware decides, mavcal.params); every IMU message is
    kept, but only these are chosen by default.
    """

    def __init__(self, sources: tuple[str, ...] = IMU_MESSAGES) -> None:
        unknown = [m for m in sources if m not in IMU_MESSAGES]
        if unknown:
            raise InputError(f"not IMU messages: {', '.join(unknown)} (expected some of {', '.join(IMU_MESSAGES)})")
        self.preferred = tuple(sources)
        self._lock = threading.Lock()
        self._imu: dict[tuple[str, int], _Table] = {}
        self._counts: dict[tuple[str, int], list[int]] = {}
        self._attitude: dict[str, _Table] = {}
        self._seq: dict[tuple[int, int], int] = {}
        self.link_lost = 0  #: packets missing from the vehicle's sequence numbers
        self.duplicates = 0  #: packets received twice in a row (dropped)
        self.received: dict[str, int] = {}
        self.latest_fc = -math.inf  #: the newest FC stamp of any IMU sample since the last reboot
        #: (t_host, name, value) of every REAL32 PARAM_VALUE: what the firmware changed while recording
        self.param_values: list[tuple[float, str, float]] = []

    def add(self, msg, t_host: float) -> None:
        if not self._count_sequence(msg):
            self.duplicates += 1
            return
        mtype = msg.get_type()
        self.received[mtype] = self.received.get(mtype, 0) + 1
        decoded = decode_imu(msg)
        if decoded is not None:
            instance, t_fc, values, valid = decoded
            key = (mtype, instance)
            self.latest_fc = max(self.latest_fc, t_fc)
            with self._lock:
                if key not in self._imu:
                    self._imu[key] = _Table(12)
                    self._counts[key] = [0, 0, 0]
                self._imu[key].append((t_fc, t_host, *values, valid))
                counts = self._counts[key]
                for bit in range(3):
                    if valid >> bit & 1:
                        counts[bit] += 1
            return
        if mtype == "PARAM_VALUE" and msg.param_type == _REAL32:
            self.param_values.append((t_host, _param_id(msg.param_id), float(msg.param_value)))
            return
        if mtype == "ATTITUDE":
            row = (msg.time_boot_ms * MS, t_host, msg.roll, msg.pitch, msg.yaw)
        elif mtype == "ATTITUDE_QUATERNION":
            # MAVLink q = (w, x, y, z) body FRD to NED; Euler 3-2-1 as (roll, pitch, yaw)
            yaw, pitch, roll = Rotation.from_quat([msg.q2, msg.q3, msg.q4, msg.q1]).as_euler("ZYX")
            row = (msg.time_boot_ms * MS, t_host, roll, pitch, yaw)
        else:
            return
        with self._lock:
            self._attitude.setdefault(mtype, _Table(5)).append(row)

    def _count_sequence(self, msg) -> bool:
        """Count the packets missing before this one; False for a duplicate of the previous packet."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        seq = msg.get_seq()
        last = self._seq.get(src)
        if last == seq:
            return False
        if last is not None:
            self.link_lost += (seq - last - 1) % 256
        self._seq[src] = seq
        return True

    def restart_sequence(self) -> None:
        """After a reboot the vehicle numbers its packets afresh (that is no loss) and its clock starts at 0."""
        self._seq.clear()
        self.latest_fc = -math.inf

    # -- queries -------------------------------------------------------------------------
    def sources(self, sensor: str, instance: int) -> list[str]:
        """Message types that carried this sensor instance, most preferred first."""
        bit = _sensor_bit(sensor)
        with self._lock:
            return [m for m in self.preferred if self._counts.get((m, instance), [0, 0, 0])[bit] > 0]

    def count(self, sensor: str = "acc", instance: int = 0, source: str | None = None) -> int:
        bit = _sensor_bit(sensor)
        if source is None:
            found = self.sources(sensor, instance)
            if not found:
                return 0
            source = found[0]
        with self._lock:
            return self._counts.get((source, instance), [0, 0, 0])[bit]

    def series(self, sensor: str, instance: int = 0, source: str | None = None) -> Series:
        bit = _sensor_bit(sensor)
        if source is None:
            found = self.sources(sensor, instance)
            if not found:
                raise InputError(
                    f"no {sensor} samples for instance {instance} were received in {'/'.join(self.preferred)} "
                    f"(streams seen: {self.received_types()})"
                )
            source = found[0]
        with self._lock:
            table = self._imu.get((source, instance))
            rows = table.view() if table is not None else np.empty((0, 12))
        rows = rows[(rows[:, 11].astype(int) >> bit & 1) == 1]
        xyz = rows[:, 2 + 3 * bit : 5 + 3 * bit]
        quantum = 0.0 if source == "HIGHRES_IMU" else INT16_QUANTUM[sensor]
        return Series(sensor, instance, source, rows[:, 0], rows[:, 1], xyz, quantum)

    def attitude(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_fc, t_host, euler (N, 3) roll, pitch, yaw rad) from ATTITUDE, else ATTITUDE_QUATERNION."""
        with self._lock:
            table = self._attitude.get("ATTITUDE") or self._attitude.get("ATTITUDE_QUATERNION")
            rows = table.view() if table is not None else np.empty((0, 5))
        return rows[:, 0], rows[:, 1], rows[:, 2:5]

    def times(self, mtype: str) -> tuple[np.ndarray, np.ndarray]:
        """(t_fc, t_host) of every sample of one message type, all instances."""
        with self._lock:
            tables = [t for (m, _), t in self._imu.items() if m == mtype]
            if mtype in self._attitude:
                tables.append(self._attitude[mtype])
            rows = [t.view()[:, :2] for t in tables]
        if not rows:
            return np.empty(0), np.empty(0)
        both = np.concatenate(rows)
        return both[:, 0], both[:, 1]

    def rate_hz(self, mtype: str, min_samples: int = 10) -> float | None:
        """Achieved rate in FC time: the best instance's samples per FC second (reboots skipped)."""
        with self._lock:
            tables = [t for (m, _), t in self._imu.items() if m == mtype]
            if mtype in self._attitude:
                tables.append(self._attitude[mtype])
            stamps = [t.view()[:, 0] for t in tables]
        best = None
        for t_fc in stamps:
            steps = np.diff(t_fc)
            steps = steps[steps > 0]
            if len(steps) + 1 >= min_samples:
                hz = len(steps) / float(np.sum(steps))
                best = hz if best is None else max(best, hz)
        return best

    def received_types(self) -> list[str]:
        return sorted(self.received)

    def missing_samples(self) -> dict[str, int]:
        """Per stream and instance, samples missing from gaps in the FC timestamps (> 1.5 periods)."""
        out: dict[str, int] = {}
        with self._lock:
            items = [(m if i == 0 else f"{m}[{i}]", t.view()[:, 0]) for (m, i), t in self._imu.items()]
            items += [(m, t.view()[:, 0]) for m, t in self._attitude.items()]
        for name, t_fc in items:
            out[name] = _gap_count(t_fc)
        return out


def _param_id(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\0", 1)[0]


def _gap_count(t_fc: np.ndarray) -> int:
    if len(t_fc) < 3:
        return 0
    steps = np.diff(t_fc)
    steps = steps[steps > 0]  # a reboot restarts the FC clock
    if len(steps) == 0:
        return 0
    period = float(np.median(steps))
    return int(np.sum(np.maximum(np.round(steps / period) - 1, 0)))


def _sensor_bit(sensor: str) -> int:
    if sensor not in SENSORS:
        raise InputError(f"unknown sensor {sensor!r}; expected one of {SENSORS}")
    return SENSORS.index(sensor)
