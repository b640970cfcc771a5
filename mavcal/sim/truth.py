"""The bench's truth file: everything the simulator knows and the client must find out over the wire.

TOML schema (SI units unless a key says otherwise; every table is optional except where noted, missing
keys take the ideal/default value below):

```toml
seed = 2                      # informational: the seed the default truth was drawn from

[rig]                         # the rig emulator's truth (mavcal.sim.rig_truth.RigTruth), see there

[earth]
gravity = 9.80665             # m/s², magnitude of g
field_intensity = 0.4595      # gauss (default: Naples)
inclination_deg = 56.3        # positive down
declination_deg = 3.6         # positive east

[[imu]]                       # one table per IMU, index 0 is the primary (RAW_IMU/SCALED_IMU)
accel_id = 2753028            # device ids the firmware reports (INS_ACC_ID / CAL_ACC0_ID ...)
gyro_id = 2752772
accel_M = [[1,0,0],[0,1,0],[0,0,1]]   # y_raw = M @ f_B + o + noise (f_B: specific force, body FRD)
accel_o = [0.0, 0.0, 0.0]             # m/s²
gyro_M = [[1,0,0],[0,1,0],[0,0,1]]    # y_raw = M @ omega_B + o + noise
gyro_o = [0.0, 0.0, 0.0]              # rad/s
accel_noise_density = 0.0     # m/s²/√Hz, one-sided: per-sample sigma = density * sqrt(rate / 2)
gyro_noise_density = 0.0      # rad/s/√Hz, same convention
accel_bias_walk = 0.0         # m/s² per √s: the bias moves by walk * sqrt(dt) * N(0,1) each sample
gyro_bias_walk = 0.0          # rad/s per √s
lpf_hz = 20.0                 # the firmware's accel/gyro low-pass (2nd-order Butterworth); 0 = none
temperature_c = 45.0          # reported die temperature once warm (warms up from 30 °C, tau 60 s)

[[compass]]                   # one table per compass, index 0 is the primary
device_id = 97539
external = true               # external: firmware uses COMPASS_ORIENTn / CAL_MAGn_ROT, else the board rotation
M = [[1,0,0],[0,1,0],[0,0,1]] # soft iron incl. the mounting rotation: y_raw = M @ m_B + o + noise
o = [0.0, 0.0, 0.0]           # hard iron, gauss
noise = 0.0                   # gauss rms per sample (white)
ring_disturbance = [0.0, 0.0, 0.0]  # gauss, a field fixed to the roll servo's ring (its motor magnets)

[link]
loss = 0.0                    # probability a datagram is dropped (both directions)
latency = 0.0                 # s, one way
jitter = 0.0                  # s, uniform extra delay in [0, jitter]; delivery order is kept
duplicate = 0.0               # probability a sent datagram arrives twice
outage = []                   # [t0, t1] simulated seconds during which nothing gets through
clock_offset = 0.0            # s added to the FC's time since boot
clock_drift_ppm = 0.0         # the FC clock runs (1 + ppm·1e-6) times the simulated clock

[fc]
uid = "0x0123456789abcdef"    # 64-bit hardware uid (a hex string: TOML ints are signed)
firmware = ""                 # major.minor.patch; "" = the flavour's (ArduPilot 4.6.2, PX4 1.15.4)
board_version = 140           # AUTOPILOT_VERSION.board_version
vendor_id = 4617
product_id = 140
loop_hz = 400.0               # the firmware's IMU sample/loop rate
boot_delay = 1.0              # s from power-on to the first HEARTBEAT
reboot_time = 5.0             # s the link stays quiet after MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
compass_start = 3.0           # ArduPilot: s after boot before the first compass reading (zeros until then)
sensors_start = 1.5           # ArduPilot: s after the first HEARTBEAT until the IMU registers (INS_ACC_ID 0 before)
highres_mag_bug = false       # ArduPilot only: HIGHRES_IMU mag in microgauss, as the 4.7-dev snapshot of
                              # autopilot_facts.md sent it (fixed upstream by PR #32286)
reboot = ""                   # the answer to MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: "" = the flavour's (ArduPilot
                              # accepts; PX4 denies, as PX4 SITL does), "accept" (a PX4 board) or "deny"
chain_fault = ""              # a mapping error injected on purpose: "accel_offset_sign" = the firmware adds
                              # IMU 1's accel offset instead of subtracting it (tests the verdict's mismatch check);
                              # "estimator_accel_offset_sign" = only its attitude estimator adds it, every stream
                              # is right (tests the verdict's worse-than-before rule)
signing_key = ""              # MAVLink 2 signing: 64 hex digits; the FC then signs what it sends and drops every
                              # packet not signed with it, as a firmware with a signing key set does
reset_at_param_set = 0        # the FC resets by itself (a brownout, a watchdog) right after storing the Nth
                              # PARAM_SET since the bench started, before it answers; 0 = never
truth_log = ""                # a file the bench appends the IMUs' drawn bias walk to, once per simulated second
                              # (JSON lines: "host" the host's time.time(), as tlogs stamp what they record,
                              # "t" simulated s, "imu" per IMU its walk's "accel" and "gyro" part, SI): for
                              # benchmarks that score against the bias in force, not the one at boot; "" = none
```

An ideal, noise-free truth is the one with every table empty (``Truth.ideal()``); ``Truth.default(seed)``
draws an MPU-6050-class sensor set inside its datasheet ranges.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
from scipy.spatial.transform import Rotation

from mavcal import tomlfile
from mavcal.conventions.frames import G0, field_ned
from mavcal.errors import InputError, brief

DEFAULT_SEED = 2

_I3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def _array(value: Any) -> np.ndarray:
    """The value as a float array, or an empty one when it is no rectangular array of numbers."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return np.empty(0)


def _matrix(value: Any, name: str) -> list[list[float]]:
    a = _array(value)
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise InputError(f"truth: {name} must be a finite 3x3 matrix, got {brief(value)}")
    if abs(np.linalg.det(a)) < 1e-6:
        raise InputError(f"truth: {name} is singular")
    return a.tolist()


def _vector(value: Any, name: str) -> list[float]:
    a = _array(value)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"truth: {name} must be a finite 3-vector, got {brief(value)}")
    return a.tolist()


def _real(value: Any, name: str) -> float:
    """A finite number (NaN or inf has no meaning in any truth value)."""
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise InputError(f"truth: {name} must be a number, got {brief(value)}")
    v = float(value)
    if not np.isfinite(v):
        raise InputError(f"truth: {name} must be finite, got {brief(value)}")
    return v


def _nonneg(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"truth: {name} must be a number, got {brief(value)}") from None
    if not np.isfinite(v) or v < 0:
        raise InputError(f"truth: {name} must be finite and >= 0, got {brief(value)}")
    return v


def _build(cls: type, table: Any, where: str) -> Any:
    """Dataclass from a TOML table, naming unknown keys instead of ignoring them."""
    if not isinstance(table, dict):
        raise InputError(f"truth: [{where}] must be a table")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise InputError(f"truth: unknown key(s) in [{where}]: {', '.join(unknown)}")
    try:
        return cls(**table)
    except (TypeError, ValueError, OverflowError) as exc:  # a value that is no number of the field's kind
        raise InputError(f"truth: [{where}]: {brief(str(exc), 120)}") from None


@dataclass
class Earth:
    gravity: float = G0
    field_intensity: float = 0.4595
    inclination_deg: float = 56.3
    declination_deg: float = 3.6

    def __post_init__(self) -> None:
        self.gravity = _nonneg(self.gravity, "earth.gravity")
        self.field_intensity = _nonneg(self.field_intensity, "earth.field_intensity")
        self.inclination_deg = float(self.inclination_deg)
        self.declination_deg = float(self.declination_deg)

    @property
    def field_ned(self) -> np.ndarray:
        """m_E in gauss."""
        return field_ned(self.field_intensity, np.radians(self.inclination_deg), np.radians(self.declination_deg))


@dataclass
class Imu:
    accel_id: int = 2753028
    gyro_id: int = 2752772
    accel_M: list = field(default_factory=lambda: [r[:] for r in _I3])
    accel_o: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    gyro_M: list = field(default_factory=lambda: [r[:] for r in _I3])
    gyro_o: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    accel_noise_density: float = 0.0
    gyro_noise_density: float = 0.0
    accel_bias_walk: float = 0.0
    gyro_bias_walk: float = 0.0
    lpf_hz: float = 20.0
    temperature_c: float = 45.0

    def __post_init__(self) -> None:
        self.accel_id, self.gyro_id = int(self.accel_id), int(self.gyro_id)
        self.accel_M = _matrix(self.accel_M, "imu.accel_M")
        self.gyro_M = _matrix(self.gyro_M, "imu.gyro_M")
        self.accel_o = _vector(self.accel_o, "imu.accel_o")
        self.gyro_o = _vector(self.gyro_o, "imu.gyro_o")
        for name in ("accel_noise_density", "gyro_noise_density", "accel_bias_walk", "gyro_bias_walk", "lpf_hz"):
            setattr(self, name, _nonneg(getattr(self, name), f"imu.{name}"))
        self.temperature_c = _real(self.temperature_c, "imu.temperature_c")


@dataclass
class Compass:
    device_id: int = 97539
    external: bool = True
    M: list = field(default_factory=lambda: [r[:] for r in _I3])
    o: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    noise: float = 0.0
    ring_disturbance: list = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def __post_init__(self) -> None:
        self.device_id = int(self.device_id)
        self.external = bool(self.external)
        self.M = _matrix(self.M, "compass.M")
        self.o = _vector(self.o, "compass.o")
        self.noise = _nonneg(self.noise, "compass.noise")
        self.ring_disturbance = _vector(self.ring_disturbance, "compass.ring_disturbance")


@dataclass
class Link:
    loss: float = 0.0
    latency: float = 0.0
    jitter: float = 0.0
    duplicate: float = 0.0
    outage: list = field(default_factory=list)
    clock_offset: float = 0.0
    clock_drift_ppm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate"):
            v = _nonneg(getattr(self, name), f"link.{name}")
            if v > 1:
                raise InputError(f"truth: link.{name} is a probability, got {v}")
            setattr(self, name, v)
        self.latency = _nonneg(self.latency, "link.latency")
        self.jitter = _nonneg(self.jitter, "link.jitter")
        if self.outage:
            bounds = [_real(t, "link.outage") for t in self.outage] if isinstance(self.outage, list) else []
            if len(bounds) != 2 or bounds[1] < bounds[0]:
                raise InputError(f"truth: link.outage must be [t0, t1] with t1 >= t0, got {brief(self.outage)}")
            self.outage = bounds
        self.clock_offset = _real(self.clock_offset, "link.clock_offset")
        self.clock_drift_ppm = _real(self.clock_drift_ppm, "link.clock_drift_ppm")


#: fc.chain_fault values: none, the firmware adding IMU 1's accel offset instead of subtracting it, or only
#: its attitude estimator doing so (the streams right, the autopilot's attitude wrong)
CHAIN_FAULTS = ("", "accel_offset_sign", "estimator_accel_offset_sign")
#: fc.reboot values: the flavour's own answer, or accepted / denied whatever the flavour
REBOOT_ANSWERS = ("", "accept", "deny")


@dataclass
class Fc:
    uid: str = "0x0123456789abcdef"
    firmware: str = ""
    board_version: int = 140
    vendor_id: int = 4617
    product_id: int = 140
    loop_hz: float = 400.0
    boot_delay: float = 1.0
    reboot_time: float = 5.0
    compass_start: float = 3.0  #: s after boot before the first compass reading (zeros until then)
    sensors_start: float = 1.5  #: s after the first HEARTBEAT until the IMU registers (its ids read 0 before)
    highres_mag_bug: bool = False
    reboot: str = ""
    chain_fault: str = ""
    signing_key: str = ""
    reset_at_param_set: int = 0
    truth_log: str = ""

    def __post_init__(self) -> None:
        self.truth_log = str(self.truth_log)
        self.highres_mag_bug = bool(self.highres_mag_bug)
        self.reset_at_param_set = int(_nonneg(self.reset_at_param_set, "fc.reset_at_param_set"))
        try:
            if self.signing_key and len(bytes.fromhex(str(self.signing_key))) != 32:
                raise ValueError
        except ValueError:
            raise InputError(f"truth: fc.signing_key must be 64 hex digits, got {brief(self.signing_key)}") from None
        if self.reboot not in REBOOT_ANSWERS:
            raise InputError(f"truth: fc.reboot must be one of {REBOOT_ANSWERS}, got {brief(self.reboot)}")
        if self.chain_fault not in CHAIN_FAULTS:
            raise InputError(f"truth: fc.chain_fault must be one of {CHAIN_FAULTS}, got {self.chain_fault!r}")
        try:
            uid = int(str(self.uid), 0)
        except ValueError:
            raise InputError(f"truth: fc.uid must be an integer (e.g. a hex string), got {brief(self.uid)}") from None
        if not 0 <= uid < 2**64:
            raise InputError(f"truth: fc.uid must fit in 64 bits, got {brief(self.uid)}")
        self.uid = f"0x{uid:016x}"
        parts = str(self.firmware).split(".")
        if self.firmware and (len(parts) != 3 or not all(p.isdigit() and int(p) < 256 for p in parts)):
            raise InputError(f"truth: fc.firmware must be major.minor.patch, got {brief(self.firmware)}")
        if not 50 <= _real(self.loop_hz, "fc.loop_hz") <= 2000:
            raise InputError(f"truth: fc.loop_hz must be within 50..2000, got {brief(self.loop_hz)}")
        self.loop_hz = float(self.loop_hz)
        self.boot_delay = _nonneg(self.boot_delay, "fc.boot_delay")
        self.reboot_time = max(_nonneg(self.reboot_time, "fc.reboot_time"), self.boot_delay)
        self.compass_start = _nonneg(self.compass_start, "fc.compass_start")
        self.sensors_start = _nonneg(self.sensors_start, "fc.sensors_start")

    @property
    def uid_int(self) -> int:
        return int(self.uid, 16)

    def version(self, flavour_default: str) -> tuple[int, int, int]:
        major, minor, patch = (int(p) for p in (self.firmware or flavour_default).split("."))
        return major, minor, patch


@dataclass
class Truth:
    rig: dict = field(default_factory=dict)
    earth: Earth = field(default_factory=Earth)
    imu: list[Imu] = field(default_factory=lambda: [Imu()])
    compass: list[Compass] = field(default_factory=lambda: [Compass()])
    link: Link = field(default_factory=Link)
    fc: Fc = field(default_factory=Fc)
    seed: int | None = None

    @classmethod
    def ideal(cls) -> Truth:
        """Noise-free, error-free sensors: the known-answer truth for tests."""
        return cls()

    @classmethod
    def from_dict(cls, d: dict) -> Truth:
        known = {"rig", "earth", "imu", "compass", "link", "fc", "seed"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(f"truth: unknown table(s): {', '.join(unknown)}")
        imus = d.get("imu", [{}])
        comps = d.get("compass", [{}])
        if not isinstance(imus, list) or not 1 <= len(imus) <= 2:
            raise InputError("truth: [[imu]] must list one or two IMUs")
        if not isinstance(comps, list) or not 1 <= len(comps) <= 2:
            raise InputError("truth: [[compass]] must list one or two compasses")
        rig = d.get("rig", {})
        if not isinstance(rig, dict):
            raise InputError("truth: [rig] must be a table")
        return cls(
            rig=rig,
            earth=_build(Earth, d.get("earth", {}), "earth"),
            imu=[_build(Imu, t, f"imu {i}") for i, t in enumerate(imus)],
            compass=[_build(Compass, t, f"compass {i}") for i, t in enumerate(comps)],
            link=_build(Link, d.get("link", {}), "link"),
            fc=_build(Fc, d.get("fc", {}), "fc"),
            seed=d.get("seed"),
        )

    def to_dict(self) -> dict:
        d: dict[str, Any] = {}
        if self.seed is not None:
            d["seed"] = self.seed
        d["rig"] = self.rig
        d["earth"] = asdict(self.earth)
        d["imu"] = [asdict(i) for i in self.imu]
        d["compass"] = [asdict(c) for c in self.compass]
        d["link"] = asdict(self.link)
        d["fc"] = asdict(self.fc)
        return d

    def dumps(self) -> str:
        return tomli_w.dumps(self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> Truth:
        d = tomlfile.load(path, "truth file")
        try:
            return cls.from_dict(d)
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from None

    @classmethod
    def default(cls, seed: int | None = None) -> Truth:
        """An MPU-6050-class FC drawn inside the datasheet ranges (PS-MPU-6000A rev 3.4, pp. 12-13).

        Per IMU: bias up to 50 mg and 20 deg/s, scale error up to 3 %, cross-axis up to 2 %; the board
        sits a few degrees off the plate and each chip a little off the board. Two IMUs, two compasses.
        """
        seed = DEFAULT_SEED if seed is None else int(seed)
        rng = np.random.default_rng(seed)
        board = Rotation.from_euler("ZYX", rng.uniform(-3, 3, 3), degrees=True).inv().as_matrix()
        imus = [_draw_imu(rng, board, i) for i in range(2)]
        compasses = [
            _draw_compass(rng, board, device_id=97539, external=True, disturbance=False),
            _draw_compass(rng, board, device_id=590114, external=False, disturbance=True),
        ]
        rig = _default_rig(rng)
        uid = int(rng.integers(0, 2**63)) | (1 << 63)
        return cls(
            rig=rig,
            imu=imus,
            compass=compasses,
            link=Link(latency=0.001, jitter=0.0005, clock_drift_ppm=round(float(rng.uniform(-30, 30)), 3)),
            fc=Fc(uid=f"0x{uid:016x}"),
            seed=seed,
        )


def _small_rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    """R_SB of a frame rotated by up to max_deg about each axis (maps body vectors into that frame)."""
    return Rotation.from_euler("ZYX", rng.uniform(-max_deg, max_deg, 3), degrees=True).inv().as_matrix()


def _scale_cross(rng: np.random.Generator, scale: float, cross: float) -> np.ndarray:
    s = np.diag(1.0 + rng.uniform(-scale, scale, 3))
    c = rng.uniform(-cross, cross, (3, 3))
    np.fill_diagonal(c, 0.0)
    return s + c


def _draw_imu(rng: np.random.Generator, board: np.ndarray, index: int) -> Imu:
    chip = _small_rotation(rng, 0.5) @ board
    accel_m = _scale_cross(rng, 0.03, 0.02) @ chip
    gyro_m = _scale_cross(rng, 0.03, 0.02) @ chip
    return Imu(
        accel_id=2753028 + 65536 * index,
        gyro_id=2752772 + 65536 * index,
        accel_M=np.round(accel_m, 9).tolist(),
        accel_o=np.round(rng.uniform(-0.050, 0.050, 3) * G0, 9).tolist(),
        gyro_M=np.round(gyro_m, 9).tolist(),
        gyro_o=np.round(np.radians(rng.uniform(-20, 20, 3)), 9).tolist(),
        accel_noise_density=400e-6 * G0,
        gyro_noise_density=float(np.radians(0.005)),
        accel_bias_walk=2e-4,
        gyro_bias_walk=2e-5,
        lpf_hz=20.0,
        temperature_c=round(float(rng.uniform(40, 50)), 2),
    )


def _draw_compass(
    rng: np.random.Generator, board: np.ndarray, *, device_id: int, external: bool, disturbance: bool
) -> Compass:
    mount = _small_rotation(rng, 3.0) @ (np.eye(3) if external else board)
    soft = np.eye(3) + rng.uniform(-0.04, 0.04, (3, 3))
    soft = (soft + soft.T) / 2  # soft iron is symmetric
    return Compass(
        device_id=device_id,
        external=external,
        M=np.round(soft @ mount, 9).tolist(),
        o=np.round(rng.uniform(-0.2, 0.2, 3), 9).tolist(),
        noise=0.002,
        ring_disturbance=np.round(rng.uniform(-0.01, 0.01, 3), 9).tolist() if disturbance else [0.0, 0.0, 0.0],
    )


def _default_rig(rng: np.random.Generator) -> dict:
    from mavcal.sim.rig_truth import RigTruth

    return RigTruth.default(rng).to_dict()
