"""Known-answer data for the math: sensor truths, pose sets, and the readings they produce.

Pure functions (numpy only), used by tests/calib to check the fits against a
truth that is known exactly. Truth follows DESIGN.md §3: y_raw = M @ x_true + o + noise. Encoder
errors model the rig (zero offset and once-per-turn nonlinearity per joint, 4096-step quantisation):
the servo holds its *reading* at the commanded angle, so the true joint is the reading minus the error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from mavcal.calib.segments import Motion, StaticPose
from mavcal.conventions.frames import G0, body_rates, field_ned, r_be, specific_force
from mavcal.conventions.sensor_model import Affine3

STEP = 2 * np.pi / 4096  #: one encoder step, rad
DEG = np.pi / 180


def draw_truth(rng: np.random.Generator, sensor: str) -> Affine3:
    """A forward model like the bench's default (MPU-6050 / HMC5883L class)."""
    bias = {"acc": 50e-3 * G0, "gyro": 20 * DEG, "mag": 0.3}[sensor]
    scale, cross, misalign = {"acc": (0.03, 0.02, 3), "gyro": (0.03, 0.02, 3), "mag": (0.08, 0.05, 5)}[sensor]
    shape = np.eye(3) + np.diag(rng.uniform(-scale, scale, 3))
    off = rng.uniform(-cross, cross, (3, 3))
    shape += off - np.diag(np.diag(off))
    rot = Rotation.from_rotvec(rng.normal(size=3) * misalign * DEG / np.sqrt(3)).as_matrix()
    return Affine3(rot @ shape, rng.uniform(-bias, bias, 3))


@dataclass(frozen=True)
class EncoderErrors:
    """Per joint (roll, pitch, yaw): zero offset (rad), once-per-turn amplitude (rad) and phase."""

    offset: np.ndarray
    amplitude: np.ndarray
    phase: np.ndarray
    quantise: bool = True

    @staticmethod
    def none() -> EncoderErrors:
        return EncoderErrors(np.zeros(3), np.zeros(3), np.zeros(3), quantise=False)

    @staticmethod
    def draw(rng: np.random.Generator, steps: float = 3, nonlinearity_deg: float = 0.05) -> EncoderErrors:
        return EncoderErrors(
            rng.uniform(-steps, steps, 3) * STEP,
            np.full(3, nonlinearity_deg * DEG),
            rng.uniform(0, 2 * np.pi, 3),
        )

    def true_from_reading(self, reading: np.ndarray) -> np.ndarray:
        return reading - self.offset - self.amplitude * np.sin(reading + self.phase)

    def reading(self, commanded: np.ndarray) -> np.ndarray:
        return np.round(commanded / STEP) * STEP if self.quantise else np.asarray(commanded, float)


def pose_set(name: str, rng: np.random.Generator | None = None) -> np.ndarray:
    """(N, 3) euler (roll, pitch, yaw) of a static plan; yaw varied so the magnetometer sees more."""
    q = np.pi / 4
    faces = [(0, 0), (np.pi, 0), (np.pi / 2, 0), (-np.pi / 2, 0), (0, np.pi / 2), (0, -np.pi / 2)]
    edges = [(r, 0) for r in (q, 3 * q, -3 * q, -q)] + [
        (r, p) for r in (0, np.pi / 2, np.pi, -np.pi / 2) for p in (q, -q)
    ]
    sets = {
        "faces": faces,
        "paper": faces + [(q, 0), (0, q), (np.pi / 2, q)],
        "faces_edges": faces + edges,
    }
    if name not in sets:
        raise ValueError(f"unknown pose set {name!r}; have {sorted(sets)}")
    rp = np.array(sets[name], float)
    yaw = (
        rng.uniform(-np.pi, np.pi, len(rp)) if rng is not None else np.linspace(-np.pi, np.pi, len(rp), endpoint=False)
    )
    return np.column_stack([rp, yaw])


def static_poses(
    truth: Affine3,
    commanded: np.ndarray,
    sensor: str,
    sigma: float,
    n: int,
    rng: np.random.Generator | None,
    encoder: EncoderErrors | None = None,
    field: np.ndarray | None = None,
) -> list[StaticPose]:
    """Pose means as segments.find_statics would give them (n independent samples of std sigma)."""
    enc = encoder or EncoderErrors.none()
    reading = enc.reading(np.asarray(commanded, float))
    true = enc.true_from_reading(reading)
    x = specific_force(true) if sensor == "acc" else r_be(true) @ field if sensor == "mag" else np.zeros((len(true), 3))
    y = truth.apply(x)
    if rng is not None and sigma > 0:
        y = y + rng.normal(size=y.shape) * sigma / np.sqrt(n)
    cov = np.eye(3) * sigma**2 / n
    return [
        StaticPose(sensor, 0, i, reading[i], y[i], cov, np.full(3, sigma), n, (float(i), float(i) + 1))
        for i in range(len(y))
    ]


def rotations(rates_deg: tuple[float, ...], angle_deg: float, both_directions: bool) -> list[tuple[int, float, float]]:
    """(joint, rate rad/s, angle rad) of single-joint rotations about each axis, for the gyro."""
    out = []
    for joint in range(3):
        for rate in rates_deg:
            for sign in (1, -1) if both_directions else (1,):
                out.append((joint, sign * rate * DEG, sign * angle_deg * DEG))
    return out


def motions(
    truth: Affine3,
    moves: list[tuple[int, float, float]],
    start_euler: np.ndarray,
    sigma: float,
    rate_hz: float,
    rng: np.random.Generator | None,
    encoder: EncoderErrors | None = None,
) -> list[Motion]:
    """Gyro motions as segments.find_motions would give them, each from ``start_euler``."""
    enc = encoder or EncoderErrors.none()
    out = []
    for i, (joint, rate, angle) in enumerate(moves):
        start = np.asarray(start_euler, float).copy()
        end = start.copy()
        end[joint] += angle
        read0, read1 = enc.reading(start), enc.reading(end)
        true0, true1 = enc.true_from_reading(read0), enc.true_from_reading(read1)
        duration = abs(angle / rate)
        n = int(round(duration * rate_hz))
        rot_true = body_rates(true0, true1 - true0)  # exact for one joint moving (constant body axis)
        integral = truth.A @ rot_true + truth.c * duration
        if rng is not None and sigma > 0:
            integral = integral + rng.normal(size=3) * sigma * duration / np.sqrt(n)
        out.append(
            Motion(
                instance=0,
                index=i,
                euler_start=read0,
                euler_end=read1,
                joint_delta=read1 - read0,
                rotation=body_rates(read0, read1 - read0),
                integral=integral,
                duration=duration,
                n=n,
                cov=np.eye(3) * sigma**2 / n,
            )
        )
    return out


def sweep(roll_steps: int, pitch_levels: int, samples_per_turn: int) -> np.ndarray:
    """(N, 3) commanded euler of a continuous magnetometer sweep: full roll turns at several pitches."""
    pitches = np.linspace(-np.pi / 2 * 0.9, np.pi / 2 * 0.9, pitch_levels)
    rolls = np.linspace(-np.pi, np.pi, samples_per_turn, endpoint=False)
    yaw = np.linspace(0, np.pi, roll_steps)
    rows = [(r, p, yaw[i % roll_steps]) for i, p in enumerate(pitches) for r in rolls]
    return np.array(rows)


def sweep_readings(
    truth: Affine3,
    commanded: np.ndarray,
    field: np.ndarray,
    sigma: float,
    rng: np.random.Generator | None,
    encoder: EncoderErrors | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(readings, reported euler) of magnetometer samples along a sweep."""
    enc = encoder or EncoderErrors.none()
    reading = enc.reading(commanded)
    y = truth.apply(r_be(enc.true_from_reading(reading)) @ field)
    if rng is not None and sigma > 0:
        y = y + rng.normal(size=y.shape) * sigma
    return y, reading


DEFAULT_FIELD = field_ned(0.5, 60 * DEG, 20 * DEG)  #: gauss, NED of the rig (yaw zero is not north)


def verify_maneuvers(
    rate_hz: float = 100.0, speed_deg_s: float = 30.0, hold_s: float = 1.0, repeats: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The paper's nine maneuvers (roll, pitch, yaw of 15, 30, -30 deg from level and back), repeated.

    Returns (t, commanded euler (N, 3), commanded euler rates (N, 3), segment (N,)); segment -1 is
    the still lead-in used to align the heading.
    """
    dt = 1.0 / rate_hz
    t_parts, e_parts, r_parts, s_parts = [], [], [], []
    clock = 0.0

    def add(duration: float, angle_fn, rate_fn, seg: int) -> None:
        nonlocal clock
        k = np.arange(int(round(duration * rate_hz)))
        tau = k * dt
        t_parts.append(clock + tau)
        e_parts.append(angle_fn(tau))
        r_parts.append(rate_fn(tau))
        s_parts.append(np.full(len(k), seg))
        clock += len(k) * dt

    still = (lambda tau: np.zeros((len(tau), 3)), lambda tau: np.zeros((len(tau), 3)))
    add(2 * hold_s, *still, -1)
    seg = 0
    for _ in range(repeats):
        for axis in range(3):
            for amp in (15.0, 30.0, -30.0):
                a = amp * DEG
                move = abs(a) / (speed_deg_s * DEG) * np.pi / 2  # raised cosine with that mean speed... peak

                def ang(tau, a=a, move=move, axis=axis, back=False):
                    out = np.zeros((len(tau), 3))
                    s = 0.5 * (1 - np.cos(np.pi * np.clip(tau / move, 0, 1)))
                    out[:, axis] = a * (1 - s) if back else a * s
                    return out

                def rate(tau, a=a, move=move, axis=axis, back=False):
                    out = np.zeros((len(tau), 3))
                    ds = 0.5 * np.pi / move * np.sin(np.pi * np.clip(tau / move, 0, 1))
                    out[:, axis] = -a * ds if back else a * ds
                    return out

                add(move, ang, rate, seg)
                add(hold_s, lambda tau, a=a, axis=axis: np.tile(np.eye(3)[axis] * a, (len(tau), 1)), still[1], seg)
                add(move, lambda tau, f=ang: f(tau, back=True), lambda tau, f=rate: f(tau, back=True), seg)
                add(hold_s, *still, seg)
                seg += 1
    return np.concatenate(t_parts), np.vstack(e_parts), np.vstack(r_parts), np.concatenate(s_parts)


def imu_recording(
    truths: dict[str, Affine3],
    t: np.ndarray,
    commanded: np.ndarray,
    commanded_rates: np.ndarray,
    segment: np.ndarray,
    sigma: dict[str, float],
    rng: np.random.Generator | None,
    encoder: EncoderErrors | None = None,
    field: np.ndarray = DEFAULT_FIELD,
):
    """(acc, gyro, mag Series, RigLog) of a plate following ``commanded`` (FC time = host time)."""
    from mavcal.samples import RigLog, Series

    enc = encoder or EncoderErrors.none()
    reading = enc.reading(commanded)
    true = enc.true_from_reading(commanded)
    true_rates = commanded_rates * (1 - enc.amplitude * np.cos(commanded + enc.phase))
    x = {
        "acc": specific_force(true),
        "gyro": body_rates(true, true_rates),
        "mag": np.einsum("nij,j->ni", r_be(true), field),
    }
    series = {}
    for name, truth in truths.items():
        y = truth.apply(x[name])
        if rng is not None and sigma.get(name, 0) > 0:
            y = y + rng.normal(size=y.shape) * sigma[name]
        series[name] = Series(name, 0, "synthetic", t, t, y)
    moving = np.any(np.abs(commanded_rates) > 1e-9, axis=1)
    rig = RigLog(t, reading, commanded_rates, moving, segment, t)
    return series["acc"], series["gyro"], series["mag"], rig


def trajectory(
    start: np.ndarray, steps: list[tuple], rate_hz: float = 100.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, euler, euler rates, segment) of a plan: ("hold", seconds) or ("move", target euler, seconds).

    Moves interpolate every joint from where it is to the target by a raised cosine; each step is
    its own segment.
    """
    dt = 1.0 / rate_hz
    current = np.asarray(start, float)
    ts, es, rs, ss = [], [], [], []
    clock = 0.0
    for seg, step in enumerate(steps):
        duration = step[-1]
        tau = np.arange(int(round(duration * rate_hz))) * dt
        if step[0] == "hold":
            e = np.tile(current, (len(tau), 1))
            r = np.zeros_like(e)
        else:
            target = np.asarray(step[1], float)
            s = 0.5 * (1 - np.cos(np.pi * tau / duration))
            ds = 0.5 * np.pi / duration * np.sin(np.pi * tau / duration)
            e = current + np.outer(s, target - current)
            r = np.outer(ds, target - current)
            current = target
        ts.append(clock + tau)
        es.append(e)
        rs.append(r)
        ss.append(np.full(len(tau), seg))
        clock += len(tau) * dt
    return np.concatenate(ts), np.vstack(es), np.vstack(rs), np.concatenate(ss)
