"""The virtual autopilot: a MAVLink 2 vehicle (system 1, component 1) on the simulated plate.

Each host tick `step(t)` runs the firmware loop up to simulated time t in one batch: sensors from the
plate (sensors.py), the flavour's correction chain (firmware.py), the 20 Hz low-pass, the attitude
filter, then every due message on the sample it belongs to. Behaviour follows
shared/reference/ardupilot_observed.md: only HEARTBEAT until a stream is asked for; message intervals
faster than the loop allows are denied; a reboot silences the link, restarts the boot clock and
clears the streams. Every timestamp is FC time: simulated time since boot, with the truth's clock
offset and drift.

Known simplifications: HIGHRES_IMU carries the mag in gauss as the MAVLink spec says, unless the
truth's [fc] highres_mag_bug asks for the ArduPilot snapshot's microgauss; SCALED_IMU3 needs a third IMU;
PX4 streams nothing until asked, like ArduPilot (a real PX4 has default rates). ArduPilot's compass is read
at 10 Hz (the mean of the samples since the last read) and repeated in the faster streams, and reads 0
for the first seconds after boot (sensors.CompassRead); PX4's is sent with every sample.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from mavcal.conventions.frames import G0  # noqa: E402
from mavcal.errors import InputError  # noqa: E402
from mavcal.sim.attitude import Mahony  # noqa: E402
from mavcal.sim.firmware import IDENTITY, Firmware  # noqa: E402
from mavcal.sim.gyro_cal import BootGyroCal  # noqa: E402
from mavcal.sim.link import UdpLink  # noqa: E402
from mavcal.sim.px4_gyro_cal import OnlineGyroCal  # noqa: E402
from mavcal.sim.rig_emulator import RigEmulator  # noqa: E402
from mavcal.sim.sensors import CompassModel, CompassRead, ImuModel, LowPass, PlateSampler  # noqa: E402
from mavcal.sim.truth import Truth  # noqa: E402

ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
MSG_IDS = {
    "RAW_IMU": mavlink.MAVLINK_MSG_ID_RAW_IMU,
    "SCALED_IMU": mavlink.MAVLINK_MSG_ID_SCALED_IMU,
    "SCALED_IMU2": mavlink.MAVLINK_MSG_ID_SCALED_IMU2,
    "SCALED_IMU3": mavlink.MAVLINK_MSG_ID_SCALED_IMU3,
    "HIGHRES_IMU": mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
    "ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "ATTITUDE_QUATERNION": mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "SYSTEM_TIME": mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
    "EKF_STATUS_REPORT": mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
}
MSG_NAMES = {v: k for k, v in MSG_IDS.items()}
RAW_SENSORS_STREAM = ("RAW_IMU", "SCALED_IMU2")  # STREAM_RAW_SENSORS (SCALED_IMU3 absent: two IMUs)
EXTRA1_STREAM = ("ATTITUDE",)
PARAMS_PER_TICK = 40
AHRS_HZ = 100.0  #: the attitude estimator's rate
SIGNING_EPOCH = 1420070400  #: MAVLink 2 signing timestamps count from 2015-01-01 UTC
#: EKF_STATUS_REPORT flags: before the estimator has a compass reading, and once it has (as ArduCopter
#: SITL at rest: attitude, horizontal/vertical velocity, absolute height, constant position mode)
EKF_UNINITIALIZED, EKF_ALIGNED = 0x400, 0xA7


def i16(v: float) -> int:
    """float -> int16 truncated toward zero (int() truncates), saturated, as the firmware converts."""
    n = int(v)
    return 32767 if n > 32767 else -32768 if n < -32768 else n


@dataclass
class Stream:
    name: str
    interval: float  #: simulated seconds
    next_due: float


class WalkLog:
    """The truth file's ``fc.truth_log``: the IMUs' bias walk as drawn, once per simulated second, each line
    flushed (a bench that is killed keeps what it wrote)."""

    def __init__(self, path: str) -> None:
        try:
            self.file = open(path, "a")  # open for the bench's whole life
        except OSError as exc:
            raise InputError(f"truth: fc.truth_log {path}: {exc.strerror}") from None
        self.next_t = 0.0

    def record(self, t: float, imus: list[ImuModel]) -> None:
        if t < self.next_t:
            return
        self.next_t = math.floor(t) + 1.0  # on whole seconds, whatever the batches
        walks = [{"accel": m.accel_bias.tolist(), "gyro": m.gyro_bias.tolist()} for m in imus]
        self.file.write(json.dumps({"host": time.time(), "t": t, "imu": walks}) + "\n")
        self.file.flush()


class Autopilot:
    def __init__(
        self, truth: Truth, firmware: Firmware, rig: RigEmulator, link: UdpLink, rng: np.random.Generator
    ) -> None:
        self.truth = truth
        self.fw = firmware
        self.plate = PlateSampler(rig)
        self.link = link
        self.dt = 1.0 / truth.fc.loop_hz
        self.imus = [ImuModel(imu, truth.earth.gravity, truth.fc.loop_hz, rng) for imu in truth.imu]
        self.walk_log = WalkLog(truth.fc.truth_log) if truth.fc.truth_log else None
        self.compasses = [CompassModel(c, truth.earth.field_ned, rng) for c in truth.compass]
        hz = firmware.compass_hz
        self.compass_reads = [CompassRead(hz, truth.fc.compass_start) for _ in truth.compass] if hz else []
        self.ahrs = Mahony(truth.earth.field_ned, learning=firmware.learning)
        self.ahrs_every = max(int(round(truth.fc.loop_hz / AHRS_HZ)), 1)  # samples per estimator step
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        if truth.fc.signing_key:
            self._sign(bytes.fromhex(truth.fc.signing_key))
        self.k = 0  # index of the next firmware sample
        self.unix0 = time.time()
        self.param_queue: deque[tuple[str, int, int]] = deque()  #: (name, index, count) still to send
        self.param_sets = 0  #: PARAM_SETs stored since the bench started (the truth's fc.reset_at_param_set)
        self._boot(0.0)

    def _sign(self, key: bytes) -> None:
        """Sign what the FC sends and drop what is not signed with ``key`` (pymavlink's parser refuses it)."""
        self.mav.signing.secret_key = self.rx.signing.secret_key = key
        self.mav.signing.sign_outgoing = True

    # --- time and boot ----------------------------------------------------------------------------
    def fc_time(self, t: float) -> float:
        """FC seconds since boot at simulated time t."""
        link = self.truth.link
        return (t - self.t_boot) * (1.0 + link.clock_drift_ppm * 1e-6) + link.clock_offset

    def _boot(self, t_boot: float) -> None:
        self.t_boot = t_boot
        self.t_up = t_boot + self.truth.fc.boot_delay
        self.up = False
        self.fw.registered = False
        self.t_registered = self.t_up + self.truth.fc.sensors_start
        self.streams: dict[str, Stream] = {}
        self.param_queue.clear()
        self.fw.on_boot()
        ap = self.fw.flavour == "ardupilot"
        acc_cut = self.fw.params["INS_ACCEL_FILTER"] if ap else None
        gyr_cut = self.fw.params["INS_GYRO_FILTER"] if ap else None
        rate = self.truth.fc.loop_hz
        self.lpf_acc = [LowPass(acc_cut if ap else imu.lpf_hz, rate) for imu in self.truth.imu]
        self.lpf_gyr = [LowPass(gyr_cut if ap else imu.lpf_hz, rate) for imu in self.truth.imu]
        self.ahrs.reset()
        for read in self.compass_reads:
            read.reset(t_boot)
        self.delta_angle = [0.0, 0.0, 0.0]  # gyro integrated since the last estimator step
        self.ahrs_count = 0
        self.gyro_cal = None
        if ap and self.fw.params["INS_GYR_CAL"] == 1:
            self.gyro_cal = BootGyroCal(len(self.imus), rate)
        self.online_gyro_cal = None  # PX4 starts its gyro_calibration module at boot when IMU_GYRO_CAL_EN = 1
        if not ap and self.fw.params["IMU_GYRO_CAL_EN"] == 1:
            self.online_gyro_cal = OnlineGyroCal(len(self.imus))
        self.pending_cal_ack = False
        self.next_heartbeat = self.t_up
        self.latest: tuple[dict, int, float] | None = None  # (batch, index, t) of the last sample

    def _finish_gyro_cal(self, t: float) -> None:
        cal = self.gyro_cal
        self.gyro_cal = None
        for i, offs in enumerate(cal.result):
            prefix = self.fw.imu_names(i)["gyroffs"]
            for axis, v in zip("XYZ", offs, strict=True):
                self.fw.params.set(f"{prefix}{axis}", float(v))
        if self.pending_cal_ack:
            self.pending_cal_ack = False
            self._ack(t, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, ACCEPTED if cal.converged else FAILED)
        elif not cal.converged:
            self._text(t, 4, "gyro calibration did not converge")

    def _online_gyro_cal(self, t: float, raws: list) -> None:
        slots = [self.fw.gyro_offsets(i) for i in range(len(self.imus))]
        new = self.online_gyro_cal.feed(t, [g for _, g in raws], [a for a, _ in raws], [off for _, off in slots])
        changed = []
        for (names, _), offsets in zip(slots, new, strict=True):
            if names and offsets is not None:
                for name, v in zip(names, offsets, strict=True):
                    self.fw.params.set(name, float(v))
                changed += names
        if changed:  # saved and announced, like a parameter set (the module sees its own change too)
            self.fw.parameters_changed()
            self.online_gyro_cal.parameters_changed(t)
            for name in changed:
                self._send(t, self._param_value(name))

    # --- the loop ---------------------------------------------------------------------------------
    def step(self, now: float) -> None:
        """Run the firmware up to simulated time ``now`` and put what it sent on the link."""
        k_end = int(now / self.dt) + 1
        if k_end > self.k:
            self._run_samples(self.k, k_end)
            self.k = k_end
        for data in self.link.receive(now):
            if self.up:
                self._receive(now, data)
        if self.up:
            self._send_params(now)
        self.link.flush(now)

    def _run_samples(self, k0: int, k1: int) -> None:
        ts = np.arange(k0, k1) * self.dt
        if self.t_boot > ts[-1]:  # powered off (rebooting): nothing runs
            return
        self.fw.tick(float(ts[0]))
        r_be, omega, ring = self.plate(ts)
        raws = [m.sample(r_be, omega) for m in self.imus]
        if self.walk_log is not None:
            self.walk_log.record(float(ts[-1]), self.imus)
        if self.gyro_cal is not None:
            on = ts >= self.t_boot  # a batch can straddle the power-on of a reboot
            self.gyro_cal.feed([g[on] for _, g in raws], [a[on] for a, _ in raws])
        if self.online_gyro_cal is not None and ts[-1] >= self.t_up:
            self._online_gyro_cal(ts[-1], raws)
        calibrating = self.gyro_cal is not None
        acc = [self.lpf_acc[i](self.fw.correct_accel(i, a)) for i, (a, _) in enumerate(raws)]
        gyr = [self.lpf_gyr[i](self.fw.correct_gyro(i, g, calibrating=calibrating)) for i, (_, g) in enumerate(raws)]
        mag_raw = [c.sample(r_be, ring) for c in self.compasses]
        mag = [self.fw.correct_mag(i, m) for i, m in enumerate(mag_raw)]
        mag_scaled = [self.fw.scaled_imu_mag(i, r, m) for i, (r, m) in enumerate(zip(mag_raw, mag, strict=True))]
        if self.compass_reads:
            mag, mag_scaled = self._read_compasses(ts, mag, mag_scaled)
        if self.gyro_cal is not None and self.gyro_cal.result is not None:
            self._finish_gyro_cal(ts[-1])
        batch = {
            "acc": [a.tolist() for a in acc],
            "gyr": [g.tolist() for g in gyr],
            "mag": [m.tolist() for m in mag],
            "mag_scaled": [m.tolist() for m in mag_scaled],
        }
        a0, g0, m0 = batch["acc"][0], batch["gyr"][0], batch["mag"][0]
        wrong = self.fw.estimator_accel_error(0)
        if wrong is not None:  # a chain fault in the estimator's path only: the streams stay right
            a0 = (acc[0] + wrong).tolist()
        for j, t in enumerate(ts.tolist()):
            if t < self.t_boot:
                continue
            if not self.up:
                if t < self.t_up or self.gyro_cal is not None:
                    continue
                self.up = True  # boot done: the estimator starts on calibrated gyros, the link wakes up
                self.next_heartbeat = t
                version = ".".join(str(v) for v in self.truth.fc.version(self.fw.default_firmware))
                self._text(t, 6, f"{self.fw.vehicle_name} V{version} (mavcal sim)")
            if not self.fw.registered and t >= self.t_registered:
                self.fw.registered = True
            self._ahrs_sample(a0[j], g0[j], m0[j])
            self.latest = (batch, j, t)
            if t >= self.next_heartbeat:
                self.next_heartbeat += 1.0
                self._send(t, self._heartbeat())
            for s in self.streams.values():
                if t + 1e-9 >= s.next_due:
                    s.next_due += s.interval
                    if s.next_due < t:
                        s.next_due = t + s.interval
                    self._send(t, self._message(s.name, t))

    def _read_compasses(self, ts: np.ndarray, mag: list, mag_scaled: list) -> tuple[list, list]:
        """What the streams carry: each compass's latest read (samples before a reboot's power-on are lost)."""
        on = ts >= self.t_boot
        held = []
        for read, m, s in zip(self.compass_reads, mag, mag_scaled, strict=True):
            both = np.zeros((len(ts), 6))
            both[on] = read(ts[on], np.hstack([m, s])[on])
            held.append(both)
        return [h[:, :3] for h in held], [h[:, 3:] for h in held]

    def _ahrs_sample(self, acc: list[float], gyro: list[float], mag: list[float]) -> None:
        """Feed the estimator at AHRS_HZ with the gyro averaged over its step (EKF3 runs at 100 Hz on
        delta angles too), the latest accel and mag."""
        d = self.delta_angle
        d[0] += gyro[0]
        d[1] += gyro[1]
        d[2] += gyro[2]
        self.ahrs_count += 1
        if self.ahrs_count == self.ahrs_every:
            n = self.ahrs_count
            self.ahrs.update(acc, (d[0] / n, d[1] / n, d[2] / n), mag, n * self.dt)
            self.delta_angle = [0.0, 0.0, 0.0]
            self.ahrs_count = 0

    # --- outgoing ---------------------------------------------------------------------------------
    def _send(self, t: float, msg) -> None:
        if msg is None:
            return
        if self.mav.signing.sign_outgoing:  # a signing timestamp follows the clock (a receiver refuses old ones)
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, _signing_now())
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.link.send(t, buf)

    def _text(self, t: float, severity: int, text: str) -> None:
        self._send(t, mavlink.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    def _ack(self, t: float, command: int, result: int) -> None:
        self._send(t, mavlink.MAVLink_command_ack_message(command, result, 0, 0, 0, 0))

    def _heartbeat(self):
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR,
            self.fw.autopilot,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED,
            0,
            mavlink.MAV_STATE_STANDBY,
            3,
        )

    def _temperature(self, i: int, t: float) -> float:
        """Die temperature in °C: warms up from 30 °C after boot (nothing depends on it)."""
        warm = self.truth.imu[i].temperature_c
        return warm - (warm - 30.0) * math.exp(-max(t - self.t_boot, 0.0) / 60.0)

    def _sample(self, key: str, i: int) -> list[float]:
        """Sensor ``key`` of instance i at the latest firmware sample (zeros if there is no such sensor)."""
        batch, j, _ = self.latest
        series = batch[key]
        return series[i][j] if i < len(series) else [0.0, 0.0, 0.0]

    def _imu_fields(self, imu: int, compass: int) -> list[int]:
        a, g, m = self._sample("acc", imu), self._sample("gyr", imu), self._sample("mag_scaled", compass)
        k = 1000.0 / G0
        return [i16(a[0] * k), i16(a[1] * k), i16(a[2] * k)] + [i16(v * 1000.0) for v in (*g, *m)]

    def _message(self, name: str, t: float):
        if self.latest is None:
            return None
        t_fc = self.fc_time(t)
        usec = round(t_fc * 1e6)  # to the nearest µs: k * dt carries float dust
        ms = int(usec // 1000)
        if name == "RAW_IMU":
            return mavlink.MAVLink_raw_imu_message(usec, *self._imu_fields(0, 0), 0, i16(self._temperature(0, t) * 100))
        if name == "SCALED_IMU":
            return mavlink.MAVLink_scaled_imu_message(ms, *self._imu_fields(0, 0), i16(self._temperature(0, t) * 100))
        if name == "SCALED_IMU2":
            if len(self.imus) < 2:
                return None
            return mavlink.MAVLink_scaled_imu2_message(ms, *self._imu_fields(1, 1), i16(self._temperature(1, t) * 100))
        if name == "SCALED_IMU3":  # accepted by PX4 whatever the IMU count, sent only for a third IMU
            if len(self.imus) < 3:
                return None
            return mavlink.MAVLink_scaled_imu3_message(ms, *self._imu_fields(2, 2), i16(self._temperature(2, t) * 100))
        if name == "HIGHRES_IMU":
            a, g, m = self._sample("acc", 0), self._sample("gyr", 0), self._sample("mag", 0)
            if self.truth.fc.highres_mag_bug and self.fw.flavour == "ardupilot":
                m = [v * 1e6 for v in m]  # get_field() (mG) * 1000 "to gauss"
            if self.fw.flavour == "px4":  # PX4 subtracts its estimator's gyro bias (ours has no accel bias)
                g = [v - b for v, b in zip(g, self.ahrs.bias, strict=True)]
            return mavlink.MAVLink_highres_imu_message(
                usec, *a, *g, *m, 1013.25, 0.0, 0.0, self._temperature(0, t), 0x11FF, 0
            )
        if name == "ATTITUDE":
            return mavlink.MAVLink_attitude_message(ms, *self._vehicle_attitude()[0], *self.ahrs.rate)
        if name == "ATTITUDE_QUATERNION":
            q = self._vehicle_attitude()[1]
            return mavlink.MAVLink_attitude_quaternion_message(ms, *q, *self.ahrs.rate, [0.0] * 4)
        if name == "EKF_STATUS_REPORT":
            flags = EKF_ALIGNED if self.ahrs.mag_seen else EKF_UNINITIALIZED
            return mavlink.MAVLink_ekf_status_report_message(flags, 0.0, 0.0, 0.0, self.ahrs.heading_error / 0.5, 0.0)
        if name == "SYSTEM_TIME":
            return mavlink.MAVLink_system_time_message(int(self.unix0 * 1e6 + t * 1e6), ms)
        return None

    def _vehicle_attitude(self) -> tuple[tuple[float, float, float], list[float]]:
        """The estimator's attitude with the firmware's attitude trim applied: (roll, pitch, yaw), [w, x, y, z]
        (plain floats without a trim: this runs for every ATTITUDE message)."""
        trim = self.fw.attitude_trim()
        if trim is IDENTITY:
            return self.ahrs.euler(), list(self.ahrs.q or (1.0, 0.0, 0.0, 0.0))
        w, x, y, z = self.ahrs.q or (1.0, 0.0, 0.0, 0.0)
        r = Rotation.from_quat([x, y, z, w]) * Rotation.from_matrix(trim.T)
        x, y, z, w = r.as_quat()
        return tuple(r.as_euler("ZYX")[::-1]), [w, x, y, z]

    def _autopilot_version(self):
        fc = self.truth.fc
        major, minor, patch = fc.version(self.fw.default_firmware)
        version = (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
        return mavlink.MAVLink_autopilot_version_message(
            self.fw.capabilities,
            version,
            0,
            0,
            fc.board_version,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            fc.vendor_id,
            fc.product_id,
            fc.uid_int,
            [0] * 18,
        )

    def _param_value(self, name: str, index: int | None = None, count: int | None = None):
        """PARAM_VALUE; ``index`` None: the name's place in the list now (65535 for one left out of it)."""
        value, ptype = self.fw.wire_value(name)
        listed = self.fw.listed() if index is None or count is None else None
        if index is None:
            index = listed.index(name) if name in listed else 65535
        count = len(listed) if count is None else count
        return mavlink.MAVLink_param_value_message(name.encode(), value, ptype, count, index)

    def _send_params(self, t: float) -> None:
        for _ in range(min(PARAMS_PER_TICK, len(self.param_queue))):
            name, index, count = self.param_queue.popleft()
            self._send(t, self._param_value(name, index, count))

    # --- incoming ---------------------------------------------------------------------------------
    def _receive(self, t: float, data: bytes) -> None:
        try:
            msgs = self.rx.parse_buffer(data) or []
        except mavlink.MAVError:
            return
        for msg in msgs:
            kind = msg.get_type()
            handler = getattr(self, f"_on_{kind.lower()}", None)
            if handler is None:
                continue
            if getattr(msg, "target_system", 1) not in (0, 1) or getattr(msg, "target_component", 1) not in (0, 1):
                continue  # addressed to another vehicle or component
            handler(t, msg)

    def _on_timesync(self, t: float, msg) -> None:
        if msg.tc1 == 0:
            self._send(t, mavlink.MAVLink_timesync_message(int(self.fc_time(t) * 1e9), msg.ts1))

    def _on_param_request_list(self, t: float, msg) -> None:
        self.param_queue.clear()  # a new request restarts the list
        listed = self.fw.listed()
        self.param_queue.extend((name, i, len(listed)) for i, name in enumerate(listed))

    def _on_param_request_read(self, t: float, msg) -> None:
        if msg.param_index >= 0:
            listed = self.fw.listed()
            if msg.param_index < len(listed):
                self._send(t, self._param_value(listed[msg.param_index], msg.param_index, len(listed)))
            return
        name = _param_name(msg.param_id)
        if name in self.fw.params:  # listed or not (ArduPilot answers a hidden CUST_ROT1_ROLL by name)
            self._send(t, self._param_value(name))

    def _on_param_set(self, t: float, msg) -> None:
        name = _param_name(msg.param_id)
        raw4 = _raw_param_value(bytes(msg.get_msgbuf()))
        echo = self.fw.handle_set(name, raw4, msg.param_type)
        if echo:
            self.param_sets += 1
            if self.param_sets == self.truth.fc.reset_at_param_set:  # stored, then power gone before the answer
                self._power_cycle(t)
                return
        if echo and self.online_gyro_cal is not None:
            self.online_gyro_cal.parameters_changed(t)
        for n in echo or ():
            self._send(t, self._param_value(n, 65535 if self.fw.flavour == "ardupilot" else None))

    def _on_request_data_stream(self, t: float, msg) -> None:
        names = {
            mavlink.MAV_DATA_STREAM_RAW_SENSORS: RAW_SENSORS_STREAM,
            mavlink.MAV_DATA_STREAM_EXTRA1: EXTRA1_STREAM,
            mavlink.MAV_DATA_STREAM_ALL: RAW_SENSORS_STREAM + EXTRA1_STREAM,
        }.get(msg.req_stream_id, ())
        for name in names:
            if name not in self.fw.streamable:
                continue
            if msg.start_stop and msg.req_message_rate > 0:
                self._set_stream(t, name, 1.0 / min(msg.req_message_rate, 50))
            else:
                self.streams.pop(name, None)

    def _set_stream(self, t: float, name: str, interval: float) -> None:
        self.streams[name] = Stream(name, interval, t + interval)

    def _on_command_long(self, t: float, msg) -> None:
        cmd = msg.command
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(t, cmd, self._set_message_interval(t, int(msg.param1), msg.param2))
        elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = MSG_NAMES.get(int(msg.param1))
            if name is None or name not in self.fw.streamable:
                self._ack(t, cmd, DENIED)
                return
            s = self.streams.get(name)
            self._ack(t, cmd, ACCEPTED)
            interval = 0 if s is None else int(round(s.interval * 1e6))
            self._send(t, mavlink.MAVLink_message_interval_message(int(msg.param1), interval))
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            self._request_message(t, cmd, int(msg.param1))
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(t, cmd, ACCEPTED)
            self._send(t, self._autopilot_version())
        elif cmd == mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if int(msg.param1) not in (1, 3):
                self._ack(t, cmd, UNSUPPORTED)
                return
            answer = {"accept": ACCEPTED, "deny": DENIED}.get(self.truth.fc.reboot, self.fw.reboot_result)
            if answer != ACCEPTED:
                self._ack(t, cmd, answer)
                return
            self._ack(t, cmd, ACCEPTED)
            self.link.flush(t)
            self._power_cycle(t)
        elif cmd == mavlink.MAV_CMD_PREFLIGHT_CALIBRATION:
            self._preflight_calibration(t, msg)
        else:
            self._ack(t, cmd, UNSUPPORTED)

    def _power_cycle(self, t: float) -> None:
        """Restart: the link is quiet for the truth's reboot time, then the firmware boots afresh."""
        fc = self.truth.fc
        self._boot(t + fc.reboot_time - fc.boot_delay)

    def _set_message_interval(self, t: float, msg_id: int, interval_us: float) -> int:
        name = MSG_NAMES.get(msg_id)
        if name is None or name not in self.fw.streamable:
            return self.fw.unstreamable_result
        if interval_us == -1 or interval_us == 0:  # stop / default rate (no default streams here)
            self.streams.pop(name, None)
            return ACCEPTED
        if interval_us < 0:
            return DENIED
        interval_ms = max(int(interval_us // 1000), 1)
        loop_us = 1e6 / self.truth.fc.loop_hz
        if interval_ms * 800 < loop_us:  # GCS_MAVLINK::cap_message_interval
            self._text(t, 4, f"Requested rate {1000 / interval_ms:.0f} Hz for {name} too fast")
            return DENIED
        self._set_stream(t, name, min(interval_us, 60e6) * 1e-6)
        return ACCEPTED

    def _request_message(self, t: float, cmd: int, msg_id: int) -> None:
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._ack(t, cmd, ACCEPTED)
            self._send(t, self._autopilot_version())
        elif msg_id in MSG_NAMES and MSG_NAMES[msg_id] in self.fw.streamable:
            self._ack(t, cmd, ACCEPTED)
            self._send(t, self._message(MSG_NAMES[msg_id], self.latest[2] if self.latest else t))
        else:
            self._ack(t, cmd, DENIED)

    def _preflight_calibration(self, t: float, msg) -> None:
        cmd = msg.command
        if self.fw.flavour != "ardupilot":
            self._ack(t, cmd, UNSUPPORTED)
            return
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        if p[0] == 1:  # gyro cal: acknowledged when it finishes, as AP's blocking calibrate_gyros()
            self.gyro_cal = BootGyroCal(len(self.imus), self.truth.fc.loop_hz)
            self.pending_cal_ack = True
        elif p[4] == 76 or p[1] == 76:  # force_save_calibration (INS_ACCn_ID / COMPASS_DEV_ID kept)
            self._ack(t, cmd, ACCEPTED)
        else:
            self._ack(t, cmd, UNSUPPORTED)


def _raw_param_value(packet: bytes) -> bytes:
    """The 4 bytes of PARAM_SET.param_value as sent (bytewise ints must not pass through a float)."""
    start = 10 if packet[0] == 0xFD else 6  # MAVLink 2 / 1 header
    length = packet[1]  # MAVLink 2 trims trailing zero bytes of the payload
    return packet[start : start + min(length, 4)].ljust(4, b"\0")


def _param_name(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\0", 1)[0]


def _signing_now() -> int:
    """The wall clock as a MAVLink 2 signing timestamp: 10 us units since 2015 (receivers compare it to theirs)."""
    return int((time.time() - SIGNING_EPOCH) * 1e5)
