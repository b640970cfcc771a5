"""What mavcal needs to know of an autopilot firmware, as one protocol with one implementation each.

Everything that differs between ArduPilot and PX4 is a method or attribute of :class:`Autopilot`:
the parameter names per sensor and instance, the correction chain, the neutral values, which changes
need a reboot and which must be force-saved, the boot-time learners, the validation rules, how the
rotations are held, the parameter encoding on the wire and the parameter file formats. Callers pick
the implementation by the name the bridge reports (:func:`autopilot`) and never test that name
themselves; adding a firmware is one module and one line in :data:`AUTOPILOTS`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import InputError
from mavcal.params import ardupilot, px4
from mavcal.params.hold import Draft
from mavcal.params.rules import Rule
from mavcal.params.values import Params


class Autopilot(Protocol):
    name: str  #: as the bridge reports it and records store it: "ardupilot", "px4"
    label: str  #: for messages: "ArduPilot", "PX4"
    mav_autopilot: int  #: the MAV_AUTOPILOT its heartbeat carries
    sensors: tuple[str, ...]
    max_instances: int
    param_encoding: str  #: MAVLink parameter encoding ("c_cast", "bytewise") when AUTOPILOT_VERSION is silent
    imu_sources: tuple[str, ...]  #: the IMU messages a calibration records and inverts, most preferred first
    param_files: tuple[str, ...]  #: the session's parameter files in the firmware's own formats, main one first
    boot_learners: tuple[str, ...]  #: parameters that make the firmware re-learn gyro offsets by itself
    started_params: tuple[str, ...]  #: set by the firmware once its sensors registered (0 while it starts)
    estimator_boot_s: float  #: FC seconds after boot before its estimator has converged (the plate kept still)
    #: enable -> the parameters the firmware leaves out of its list while that enable is 0, yet reads and sets
    #: by name (ArduPilot's CUST_ROTn_*): a backup, a restore and a projection read them by name
    unlisted: dict[str, tuple[str, ...]]
    level_trim_names: tuple[str, ...]  #: roll and pitch trim on the attitude (rad); () if the board rotation levels
    rules: list[Rule]  #: documented ranges and sanity limits
    #: a vector of :meth:`live_vectors` the running firmware takes only if it moved by more than this (0: none)
    live_reload_min: float
    live_reload_s: float  #: ... and looks at parameter changes at most this often (FC s)

    # -- names and instances --------------------------------------------------------------
    def offset_names(self, sensor: str, i: int) -> list[str]: ...

    def scale_names(self, sensor: str, i: int) -> list[str]:
        """Per-axis scales (the compass's diagonal); [] where the firmware has none."""
        ...

    def id_name(self, sensor: str, i: int) -> str: ...

    def instances(self, params: Params, sensor: str) -> list[int]: ...

    def storage_instance(self, params: Params, sensor: str, stream_instance: int) -> int: ...

    # -- what the firmware does with the values -------------------------------------------
    def chain(self, params: Params, sensor: str, instance: int) -> Affine3:
        """reported = chain.apply(raw), ``instance`` a parameter block."""
        ...

    def stream_chain(self, params: Params, sensor: str, instance: int, source: str) -> Affine3:
        """What turns raw data into what the ``source`` stream of a stream instance carries."""
        ...

    def driver_step(self, params: Params, sensor: str, instance: int) -> float:
        """The step of a truncation toward zero before the chain (PX4's simulated FIFO), 0 for none."""
        ...

    def self_learned(self, params: Params) -> list[str]:
        """Parameters the running firmware writes by itself (PX4's online gyro calibration)."""
        ...

    def neutral(self, params: Params) -> dict[str, float]: ...

    def needs_reboot(self, name: str) -> bool: ...

    def reboot_settles(self, changed: list[str]) -> bool:
        """Whether a reboot after these changes lets the estimator start from the new values, where it
        would otherwise take long to re-converge from states learned on the old ones."""
        ...

    def live_vectors(self, names: list[str]) -> list[list[str]]:
        """The parameter vectors holding one of ``names`` that the running firmware reloads only when they
        move by more than ``live_reload_min`` (PX4's sensor_calibration), else keeps the old in force."""
        ...

    def prearm_problems(self, merged: Params, values: Params) -> list[str]: ...

    def save_commands(self, changed: list[str]) -> list[tuple[str, tuple[float, ...], str]]:
        """(what, MAV_CMD_PREFLIGHT_CALIBRATION params 1-7, which param) to force-save after an upload."""
        ...

    def learner_notes(self, merged: Params, changed: list[str]) -> list[str]: ...

    # -- holding a fit (mavcal.params.projection) ----------------------------------------
    def hold_board(self, draft: Draft, target: np.ndarray) -> None:
        """Choose the shared board rotation closest to ``target`` that the firmware can hold."""
        ...

    def imu_rotation(self, draft: Draft, sensor: str, i: int, target: np.ndarray) -> np.ndarray: ...

    def accel_offsets(self, draft: Draft, i: int, offset: np.ndarray) -> np.ndarray:
        """The offsets to store (a firmware may refuse some values, e.g. all zero)."""
        ...

    def hold_mag(self, draft: Draft, i: int, k: Affine3, truth: np.ndarray, w: np.ndarray | None = None) -> None:
        """Offsets refitted with weights w over the envelope's truth (default equal)."""
        ...

    def keep_after_neutral(self, draft: Draft, sensors: set[str]) -> None:
        """Put back values that neutralising turned off and the calibration does not replace."""
        ...

    def rotation_removed(self, params: Params, sensor: str, i: int, k: np.ndarray) -> np.ndarray:
        """K with the rotation the firmware will apply taken out, on the side the firmware applies it."""
        ...

    def attitude_trim(self, params: Params) -> np.ndarray:
        """T: the attitude the firmware reports is R_EB @ T.T (identity without an attitude trim)."""
        ...


AUTOPILOTS: dict[str, Autopilot] = {ap.name: ap for ap in (ardupilot.ArduPilot(), px4.PX4())}


def autopilot(name: str) -> Autopilot:
    try:
        return AUTOPILOTS[name]
    except KeyError:
        raise InputError(f"unknown autopilot {name!r} (expected one of {', '.join(AUTOPILOTS)})") from None
