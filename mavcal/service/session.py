"""One calibration, end to end: the job `mavcal calibrate` runs and the fleet and the service repeat.

Order, and why:
  1. connect the rig and the FC, identify it, back up every parameter (fsynced) before anything changes;
  2. `verify` maneuvers with the vehicle as it was (the "before" of the autopilot's own ATTITUDE);
  3. the calibration plan while recording; the vehicle is left as it was, and its own correction chain is
     inverted exactly (mavcal.params.neutral), so the fit sees the sensor as the FC sends it with its
     calibration neutral;
  4. fit (mavcal.calib), project onto what the autopilot can hold, validate, upload (safe: restore on failure);
  5. `verify` again with the new parameters (the "after"), checked with mavcal's EKF and the autopilot's ATTITUDE.
Whatever fails, the rig is stopped safely by its context manager and the vehicle's parameters are
restored from the backup if any had changed.
"""

from __future__ import annotations

import datetime as dt
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from mavcal import __version__
from mavcal.calib.pipeline import FitPolicy, Recording, fit_recording
from mavcal.errors import (
    LinkError,
    MavcalError,
    UserAbort,
)
from mavcal.params.values import f32
from mavcal.service.bundle import new_session_dir, save_rig_log, write_json
from mavcal.service.fitting import raw_recording
from mavcal.service.inputs import Inputs, check_inputs
from mavcal.service.journal import KEPT, RESTORE_FAILED, RESTORED, Journal
from mavcal.service.options import DEFAULT_THRESHOLDS, CalibrateOptions, signing_key
from mavcal.service.phase import Phase, load_phase
from mavcal.service.records import CalibrationRecord, SensorRecord, SessionRecord

Progress = Callable[[dict], None]

#: the rate of each of the firmware's IMU streams (Autopilot.imu_sources) and of the attitude, Hz
IMU_RATE_HZ = 100.0
ATTITUDE_RATES = {"ATTITUDE": 50.0}
#: host seconds without a heartbeat after which the FC counts as gone (both send one a second of FC time;
#: PX4 SITL in lockstep on a loaded 2-core machine was seen silent for 3.6 s, the bench for 5.2 s)
LINK_TIMEOUT_S = 8.0
#: heartbeats are sent once a second: after this long without one, unanswered requests mean the FC is gone
HEARTBEATS_MISSED_S = 2.5
#: host seconds to wait for the autopilot's first heartbeat
CONNECT_TIMEOUT_S = 45.0


class _Emitter:
    def __init__(self, progress: Progress | None, stop: threading.Event | None) -> None:
        self.progress = progress
        self.stop = stop
        self.phase = "connect"

    def __call__(self, phase: str | None = None, **event: Any) -> None:
        if self.stop is not None and self.stop.is_set():
            raise UserAbort("stopped on request")
        if phase:
            self.phase = phase
        if self.progress is not None:
            self.progress({"phase": self.phase, **event})


def calibrate(
    opts: CalibrateOptions,
    progress: Progress | None = None,
    stop: threading.Event | None = None,
    inputs: Inputs | None = None,
) -> SessionRecord:
    """Run one calibration. Usage errors raise InputError before anything is created or opened (``inputs``:
    the options already checked); other failures come back in the result (ok False, exit_code, error);
    a user abort (Ctrl-C or ``stop``) raises, as UserAbort, after the rig and the vehicle are safe."""
    inputs = inputs or check_inputs(opts)
    bundle = new_session_dir(opts.out)
    result = SessionRecord(bundle=bundle)
    emit = _Emitter(progress, stop)
    try:
        _Session(opts, bundle, result, emit).run(inputs)
        result.ok, result.exit_code = True, 0
    except UserAbort as exc:
        result.error, result.exit_code = str(exc) or "interrupted", UserAbort.exit_code
        _write_result(bundle, result)
        _write_calibration(bundle, result, emit.phase)
        raise
    except KeyboardInterrupt as exc:
        result.error, result.exit_code = "interrupted (Ctrl-C)", UserAbort.exit_code
        _write_result(bundle, result)
        _write_calibration(bundle, result, emit.phase)
        raise UserAbort(result.error + _restored_note(result)) from exc
    except MavcalError as exc:
        restore_failed = result.error  # set by _restore when putting the backup back failed too: keep it
        note = f"; {restore_failed}" if restore_failed else _restored_note(result)
        result.error, result.exit_code = str(exc) + note, exc.exit_code
    _write_result(bundle, result)
    _write_calibration(bundle, result, emit.phase)
    if (bundle / "manifest.json").exists():
        from mavcal.service.report import build_report

        build_report(bundle)
    return result


def _restored_note(result: SessionRecord) -> str:
    return "; the vehicle's parameters were restored from the backup" if result.restored else ""


def _write_result(bundle: Path, result: SessionRecord) -> None:
    write_json(bundle / "result.json", result.verdict())


def _write_calibration(bundle: Path, result: SessionRecord, phase: str) -> None:
    """calibration.json on every outcome: what was fitted and projected so far, and how the run ended
    (``outcome``: exit code, the error in full, the phase it ended in)."""
    calibration = result.calibration
    calibration.autopilot = calibration.autopilot or result.identity.get("autopilot")
    calibration.outcome = {"exit_code": result.exit_code, "error": result.error, "phase": phase}
    write_json(bundle / "calibration.json", calibration)


class _Session:
    """The state of one run; methods are the phases, in the order of the module docstring."""

    def __init__(self, opts: CalibrateOptions, bundle: Path, result: SessionRecord, emit: _Emitter) -> None:
        self.opts = opts
        self.bundle = bundle
        self.result = result
        self.emit = emit
        self.thresholds = {**DEFAULT_THRESHOLDS, **opts.thresholds}
        self.changed = False  #: any parameter written since the backup
        self.journal = Journal(bundle, opts.fc)  #: where the changes stand, for whoever opens the bundle next
        self.in_force: dict[str, dict[str, float]] = {}  #: per phase, the parameters the vehicle applied
        self.learned: dict[str, dict[str, float]] = {}  #: per phase, values the firmware changed on its own
        self.shortfalls: dict[str, list[str]] = {}
        self.convergence: dict[str, dict] = {}  #: per verify phase, the wait for the estimator before it
        self.started_after_s = 0.0

    # -- the whole job ------------------------------------------------------------------------------
    def run(self, inputs: Inputs) -> None:
        from mavcal.mavlink_bridge import connect
        from mavcal.rig import plans
        from mavcal.rig.runner import Rig

        rig_config, plan = inputs.rig.config, inputs.plan
        self.rig_config = rig_config
        verify = plans.verify_plan()
        self.emit("connect")
        with Rig(rig_config) as rig:
            # a board may only start booting when the link opens (SITL does): its first heartbeat came 6 s
            # after the connection on a loaded 2-core machine, and over 15 s with four starting at once
            vehicle = connect(
                self.opts.fc, sysid=self.opts.fc_sysid, timeout=CONNECT_TIMEOUT_S, signing_key=signing_key(self.opts)
            )
            try:
                self._identify(vehicle, rig_config, plan)
                try:
                    self._settle(vehicle, "verify_before")
                    before = self._record(vehicle, rig, verify, "verify_before")
                    calib = self._record(vehicle, rig, plan, "calibration")
                    data = raw_recording(calib, self.flavour, self.in_force["calibration"])
                    fit = self._fit(calib, data)
                    projection = self._project(fit)
                    if self.opts.upload:
                        self._upload(vehicle, projection)
                    self._settle(vehicle, "verify_after")
                    after = self._record(vehicle, rig, verify, "verify_after")
                    self._verify(fit, projection, data, before, after)
                    if self.changed:
                        self.journal(KEPT)
                except BaseException:
                    self._restore(vehicle)
                    raise
            finally:
                vehicle.close()

    # -- phases -------------------------------------------------------------------------------------
    def _identify(self, vehicle, rig_config, plan) -> None:
        from mavcal.params.autopilot import autopilot
        from mavcal.rig import plans

        # parameters read while the firmware still starts are not final (ArduPilot: INS_ACC_ID 0 until
        # the IMU registers): wait for that before the identity, the backup and anything that moves
        self.emit("connect", step="waiting for the autopilot to finish starting")
        ap = autopilot(vehicle.autopilot)
        self.started_after_s = vehicle.wait_started(ap.started_params)
        ident = vehicle.identity
        self.result.identity = ident.to_dict()
        if self.opts.autopilot != "auto" and ident.autopilot != self.opts.autopilot:
            raise LinkError(f"expected a {self.opts.autopilot} autopilot on {self.opts.fc}, found {ident.autopilot}")
        if self.opts.expected_uid is not None and ident.uid != self.opts.expected_uid:
            raise LinkError(f"expected FC uid {self.opts.expected_uid:#x}, found {ident.uid:#x} on {self.opts.fc}")
        self.flavour = ident.autopilot
        from mavcal.params.autopilot import autopilot

        #: decided here, before the rig moves: the streams this firmware lets mavcal invert
        self.sources = autopilot(self.flavour).imu_sources
        self.rates = {**{m: IMU_RATE_HZ for m in self.sources}, **ATTITUDE_RATES}
        self.emit("backup")
        from mavcal.params.upload import read_all, write_backup

        self.backup = read_all(vehicle)
        self.types = dict(vehicle.params.types)
        self.result.backup = self.backup

        self.backup_path = write_backup(self.bundle / "params", self.backup, self.types, ident.sysid, ident.compid)
        missing = [s for s in ("acc", "gyro") if 0 not in ap.instances(self.backup, s)]
        if missing:  # found now, before the rig moves, rather than by the projection after the whole plan
            raise LinkError(
                f"{ap.label} reports no primary {' or '.join(missing)} (its calibration parameters or device "
                f"id are missing: {', '.join(ap.id_name(s, 0) for s in missing)}); is it still starting?"
            )
        write_json(
            self.bundle / "manifest.json",
            {
                "mavcal_version": __version__,
                "created": dt.datetime.now(dt.UTC).isoformat(),
                "identity": self.result.identity,
                "started_after_s": self.started_after_s,
                "fc": self.opts.fc,
                "backup": self.backup_path.relative_to(self.bundle),
                "rig_config": rig_config.to_toml(),
                "plan": plan.name,
                "plan_segments": plans.to_dict(plan),
                "options": _recorded_options(self.opts),
            },
        )

    def _record(self, vehicle, rig, plan, name: str) -> Phase:
        self.emit(name, segment=0, segments=len(plan.segments))
        self._read_in_force(vehicle, name)
        rec = vehicle.record(self.rates, tlog=self.bundle / f"{name}.tlog")
        try:
            if not _has_imu(rec):  # before the rig moves
                raise LinkError(self._no_usable_stream(rec))

            def on_progress(event: dict) -> None:
                rest = {k: v for k, v in event.items() if k not in ("phase", "samples")}
                self.emit(name, **rest, step=event.get("phase", ""), samples=rec.count("acc", 0))

            def fc_samples() -> int:
                if vehicle.heartbeat_age > LINK_TIMEOUT_S:
                    raise LinkError(
                        f"the FC on {self.opts.fc} stopped answering (no heartbeat for {vehicle.heartbeat_age:.1f} s)"
                    )
                return rec.count("acc", 0)

            def save(log) -> None:
                save_rig_log(self.bundle / f"rig_{name}.npz", log, time.time() - time.monotonic())

            log = rig.run(plan, fc_samples=fc_samples, on_progress=on_progress, on_abort=save)
            self._catch_up(rec)
            self.shortfalls[name] = [str(s) for s in rec.rate_report() if not s.ok]
        finally:
            rec.stop()
        save(log)
        return load_phase(self.bundle, name, self.sources, self.result.identity.get("sysid"))

    def _catch_up(self, rec) -> None:
        """The FC's samples of the plan's last seconds may still be on their way: the phase needs all of them."""
        missing = rec.catch_up()
        if missing == math.inf:
            raise LinkError(f"the FC on {self.opts.fc} went silent at the plan's end (no sample, no SYSTEM_TIME)")
        if missing > 0:
            raise LinkError(
                f"the FC's samples of the plan's last {missing:.1f} s did not arrive: its stream fell behind and "
                "stopped catching up (a host short of CPU, or a link too slow for the requested rates)"
            )

    def _read_in_force(self, vehicle, phase: str) -> None:
        """The parameters in force for a phase: the backup (and the upload), with the values the firmware
        writes on its own read afresh (PX4's online gyro calibration saves CAL_GYROn_*OFF whenever the
        vehicle has stood still long enough: before the session, while the fit runs, ...)."""
        from mavcal.params.autopilot import autopilot

        known = {**self.backup, **(self.result.params if self.changed else {})}
        names = autopilot(self.flavour).self_learned(known)
        try:
            learned = vehicle.params.get_many(names) if names else {}
        except LinkError as exc:  # unanswered requests on a silent link: say the real cause
            if vehicle.heartbeat_age > HEARTBEATS_MISSED_S:
                silent = f"no heartbeat for {vehicle.heartbeat_age:.1f} s"
                raise LinkError(f"the FC on {self.opts.fc} stopped answering ({silent}): {exc}") from exc
            raise
        self.in_force[phase] = {**known, **learned}
        moved = {n: v for n, v in learned.items() if f32(v) != f32(known[n])}
        if moved:
            self.learned[phase] = moved
            self.result.calibration.learned_by_firmware[phase] = moved

    def _no_usable_stream(self, rec) -> str:
        from mavcal.mavlink_bridge.streams import IMU_MESSAGES

        asked = "/".join(self.sources)
        report = "; ".join(str(s) for s in rec.rate_report() if not s.ok) or "no answer"
        unusable = [m for m in rec.received_types() if m not in self.sources and m in IMU_MESSAGES]
        why = f"; it does send {', '.join(unusable)}, which mavcal cannot invert on {self.flavour}" if unusable else ""
        return (
            f"the FC sent none of the IMU streams mavcal can use on {self.flavour} ({asked}){why}; "
            f"nothing was moved or changed ({report})"
        )

    def _fit(self, phase: Phase, data: Recording):
        self.emit("fit")
        fit = fit_phase(data, self.opts, self.rig_config)
        self.result.calibration = calibration_json(fit, self.flavour, phase)
        self.result.calibration.stream_shortfalls = self.shortfalls
        self.result.calibration.learned_by_firmware = self.learned
        write_json(self.bundle / "calibration.json", self.result.calibration)
        return fit

    def _project(self, fit):
        from mavcal.params.autopilot import autopilot
        from mavcal.params.projection import Envelope, project
        from mavcal.params.validate import validate

        self.emit("project")
        ap = autopilot(self.flavour)
        try:
            fits = {k: f.affine for k, f in fit.fits.items()}
            projection = project(self.flavour, fits, self.backup, envelope=Envelope.named(self.opts.envelope))
            # the boot-time gyro learners, left on, overwrite the uploaded gyro offsets at the next boot
            # (and an upload that needs a reboot could never read its own offsets back); PX4 has none to
            # switch off (params.px4.PX4.boot_learners)
            keep = {n: 0.0 for n in ap.boot_learners if n in self.backup and ("gyro", 0) in fit.fits}
            projection = replace(projection, values={**projection.values, **keep})
            validate(self.flavour, projection.values, self.backup)
        except MavcalError as exc:
            self.result.calibration.projection = {"error": str(exc)}
            write_json(self.bundle / "calibration.json", self.result.calibration)
            raise
        self.result.params = projection.values
        self.result.calibration.projection = {
            "values": projection.values,
            "reboot": list(projection.reboot),
            "envelope": projection.envelope,
            "level_untrimmed_deg": projection.level_untrimmed_deg,
            "losses": [
                {
                    "sensor": loss.sensor,
                    "instance": loss.instance,
                    "worst_deg": loss.worst_deg,
                    "sphere_deg": loss.sphere_deg,
                    "level_deg": loss.level_deg,
                    "message": loss.message,
                }
                for loss in projection.losses
            ],
            "notes": list(projection.notes),
        }
        write_json(self.bundle / "calibration.json", self.result.calibration)
        from mavcal.params import files

        (self.bundle / "params").mkdir(exist_ok=True)
        # the autopilot's own formats (the first is what `mavcal upload SESSION` reads), and JSON for scripts
        for name in [*ap.param_files, "params.json"]:
            files.write(self.bundle / "params" / name, projection.values, types=self.types)
        return projection

    def _upload(self, vehicle, projection) -> None:
        from mavcal.params.autopilot import autopilot
        from mavcal.params.upload import upload

        self.emit("upload")
        self.changed = True
        report = upload(vehicle, projection.values, self.bundle, current=self.backup, journal=self.journal)
        settle_reboot = not report.rebooted and autopilot(self.flavour).reboot_settles(list(report.changed))
        if settle_reboot:  # the estimator starts afresh on the new values instead of unlearning the old ones
            self.emit("upload", step="rebooting so that the estimator starts from the new calibration")
            vehicle.reboot()
        if settle_reboot or report.rebooted:
            vehicle.wait_started(autopilot(self.flavour).started_params)
        self.result.calibration.upload = {
            "changed": {n: list(v) for n, v in report.changed.items()},
            "rebooted": report.rebooted or settle_reboot,
            "rebooted_for_estimator": settle_reboot,
            "post_steps": list(report.post_steps),
            "notes": list(report.notes),
        }
        write_json(self.bundle / "calibration.json", self.result.calibration)

    def _settle(self, vehicle, before: str) -> None:
        """Bring the autopilot to a converged estimator (plate still) before its ATTITUDE is judged in
        ``before``; bounded, and reported in the progress and the bundle (convergence.json)."""
        from mavcal.mavlink_bridge.settle import wait_converged
        from mavcal.params.autopilot import autopilot

        def progress(waited: float, spans: tuple[float, float, float]) -> None:
            self.emit("settle", before=before, waited_s=round(waited, 1), spans_deg=[round(v, 3) for v in spans])

        self.emit("settle", before=before, waited_s=0.0)
        boot = autopilot(self.flavour).estimator_boot_s
        self.convergence[before] = wait_converged(vehicle, min_boot_s=boot, on_progress=progress).to_dict()
        write_json(self.bundle / "convergence.json", self.convergence)

    def _restore(self, vehicle) -> None:
        if not self.changed:
            return
        from mavcal.params.upload import restore

        try:
            restore(vehicle, self.backup)
            self.result.restored = True
            self.journal(RESTORED, self.backup_path)
        except MavcalError as exc:
            self.journal(RESTORE_FAILED, self.backup_path)
            self.result.error = (
                f"restoring the backup failed too ({exc}); restore by hand: mavcal params restore "
                f"{self.backup_path} --fc {self.opts.fc}"
            )

    def _verify(self, fit, projection, data: Recording, before: Phase, after: Phase) -> None:
        from mavcal.params.autopilot import autopilot
        from mavcal.service.plots import fit_plot_data, maneuver_plot_data, noise_reports
        from mavcal.service.verdict import judge, significant_losses
        from mavcal.service.verification import verify

        self.emit("verify")
        noise = noise_reports(data)
        self.result.calibration.noise = {k: r.to_dict() for k, r in noise.items()}
        write_json(self.bundle / "calibration.json", self.result.calibration)
        held = self.in_force["verify_after"] if self.opts.upload else None
        before_params = self.in_force["verify_before"]
        projected = {**self.backup, **projection.values}
        verification, checks = verify(
            fit, before, after, self.flavour, before_params, projected, held, noise, self.opts.gravity
        )
        verification["convergence"] = self.convergence
        plots = fit_plot_data(data, fit, noise, self.opts.gravity)
        plots |= maneuver_plot_data(checks)
        np.savez_compressed(self.bundle / "plot_data.npz", **plots)
        limits = self.thresholds["verify_rms_deg"], self.thresholds["verify_max_deg"]
        remains = significant_losses(projection, fit.fits)
        verdict = judge(verification, remains, limits, autopilot(self.flavour).label)
        verification["verdict"] = verdict.to_dict()
        verification["passed"] = verdict.passed
        self.result.verification = verification
        write_json(self.bundle / "verification.json", verification)
        failure = verdict.error()
        if failure is not None:
            raise failure


def _recorded_options(opts: CalibrateOptions) -> dict:
    """The options as manifest.json keeps them: paths as text, a signing key only as given or not."""
    recorded = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(opts).items()}
    if opts.signing_key is not None:
        recorded["signing_key"] = "(given)"
    return recorded


def _has_imu(rec) -> bool:
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        if rec.count("acc", 0) > 0:
            return True
        time.sleep(0.05)
    return False


def fit_phase(data: Recording, opts: CalibrateOptions, rig_config):
    """The calibration pipeline with the policy the options and the rig config set (the rest at its
    documented defaults)."""
    level = None
    if rig_config.level_pitch_deg is not None:
        level = (np.deg2rad(rig_config.level_pitch_deg), np.deg2rad(rig_config.level_sigma_deg))
    policy = FitPolicy(gravity=opts.gravity, field_intensity=opts.field_intensity, level_pitch=level)
    return fit_recording(data, policy)


def calibration_json(fit, flavour: str, phase: Phase) -> CalibrationRecord:
    """calibration.json's sensors part (README.md documents the schema)."""
    sensors = {}
    for (sensor, inst), f in sorted(fit.fits.items()):
        d = f.to_dict()
        d["source"] = phase.series[(sensor, inst)].source
        if sensor == "mag" and inst in phase.compass:
            d["sampling"] = phase.compass[inst].to_dict()  # the firmware's read period and latency
        sensors[f"{sensor}{inst}"] = SensorRecord.from_dict(d)
    rig = fit.rig.to_dict() if fit.rig is not None else None
    return CalibrationRecord(autopilot=flavour, sensors=sensors, rig=rig, warnings=list(fit.warnings))


def refit(session: Path) -> Path:
    """`mavcal fit SESSION`: the calibration phase refitted from the bundle's own recordings."""
    from mavcal.params import AUTOPILOT_NAMES, files
    from mavcal.params.autopilot import autopilot as autopilot_of
    from mavcal.service.bundle import read_table

    manifest = read_table(session / "manifest.json")
    name = Path(manifest.get("backup", str)).name
    if not 0 < len(name) <= 255:
        raise manifest.fail("backup must name a file of the bundle's params/ folder")
    backup = files.read(session / "params" / name).values  # written by write_backup
    options = manifest.table("options")
    given = [k for k in ("gravity", "field_intensity") if options.data.get(k) is not None]  # null: not given
    fields = {k: options.get(k, float) for k in given}
    opts = CalibrateOptions(fc=manifest.get("fc", str), **fields)
    autopilot = manifest.table("identity").get("autopilot", str, choices=AUTOPILOT_NAMES)
    sysid = manifest.table("identity").get("sysid", int, None, lo=1, hi=255)
    phase = load_phase(session, "calibration", autopilot_of(autopilot).imu_sources, sysid)
    from mavcal.rig import config as rig_config

    if "rig_config" not in manifest:
        raise manifest.fail("rig_config: missing")
    rig = rig_config.from_dict(manifest.table("rig_config").data, source=f"{session / 'manifest.json'}: rig_config")
    old = CalibrationRecord.read(session / "calibration.json") if (session / "calibration.json").exists() else None
    in_force = {**backup, **(old.learned_by_firmware.get("calibration", {}) if old else {})}
    fit = fit_phase(raw_recording(phase, autopilot, in_force), opts, rig)
    calibration = calibration_json(fit, autopilot, phase)
    if old is not None:
        calibration.projection, calibration.upload = old.projection, old.upload
        calibration.learned_by_firmware = old.learned_by_firmware
        calibration.noise = old.noise  # measured on the phase, not refitted: the report reads it
        calibration.outcome = old.outcome  # how the run ended
    write_json(session / "calibration.json", calibration)
    return session / "calibration.json"
