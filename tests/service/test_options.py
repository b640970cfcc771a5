"""The calibrate options are defined once (mavcal.service.options): every CLI flag, API field and manifest
key of a session option comes from that definition, and each surface hands the same values to the session."""

from __future__ import annotations

import argparse

import pytest

from mavcal.cli import build_parser, main
from mavcal.cli import calibrate as service_cli
from mavcal.errors import InputError
from mavcal.fleet import manifest
from mavcal.fleet.batch import session_options
from mavcal.fleet.manifest import RigSpec, load_manifest
from mavcal.server.api import JobRequest
from mavcal.service import options
from tests.service.test_manifest import GOOD


def _calibrate_parser(name: str = "calibrate") -> argparse.ArgumentParser:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


@pytest.mark.parametrize("command", ["calibrate", "demo"])
def test_every_cli_flag_is_a_session_option_or_the_cli_s_own(command):
    actions = [a for a in _calibrate_parser(command)._actions if a.dest != "help"]
    dests = {a.dest for a in actions}
    wanted = {f.name for f in options.options("cli")} - ({"fc"} if command == "demo" else set())
    assert dests - set(service_cli.CLI_ONLY) == wanted
    for f in options.options("cli"):
        for action in (a for a in actions if a.dest == f.name and a.help and not a.help.startswith("the opposite")):
            assert action.help.startswith(options.spec(f.name).help), f.name


def test_every_api_field_is_a_session_option_or_the_job_s_own():
    fields = JobRequest.model_fields
    assert set(fields) - {"rig", "vehicle"} == {f.name for f in options.options("api")}
    for f in options.options("api"):
        assert fields[f.name].description == options.spec(f.name).help


def test_every_manifest_key_is_a_session_option_or_the_manifest_s_own(tmp_path):
    path = tmp_path / "m.toml"
    for table, surface, own in (("batch", "batch", manifest.BATCH_OWN), ("vehicles", "vehicle", manifest.VEHICLE_OWN)):
        keys = {options.manifest_key(f) for f in options.options(surface)} | set(own)
        probe = "[batch]\nnot_an_option = 1\n" if table == "batch" else "[[vehicles]]\nname = 'v'\nnot_an_option = 1\n"
        path.write_text(probe + '[[rigs]]\nname = "r"\nport = "/dev/x"\nfc = "udp:14550"\n')
        with pytest.raises(InputError, match="allowed: " + ", ".join(sorted(keys))):
            load_manifest(path)


def test_the_three_surfaces_hand_the_session_the_same_options(tmp_path):
    """One vehicle described three ways (flags, a job request, a manifest) gives one CalibrateOptions."""
    rig = RigSpec("rig-a", "udpin:127.0.0.1:14550", port="/dev/ttyUSB0")
    args = _calibrate_parser().parse_args(
        ["--fc", rig.fc, "--rig", "/dev/ttyUSB0", "--plan", "paper", "--no-upload", "--expected-uid", "0x1234",
         "--autopilot", "ardupilot", "--threshold", "verify_rms_deg=2.5", "--gravity", "9.8036",
         "--field-intensity", "0.46"]
    )  # fmt: skip
    from_cli = service_cli.calibrate_options(args)
    request = JobRequest(rig="rig-a", plan="paper", upload=False, expected_uid=0x1234, autopilot="ardupilot",
                         thresholds={"verify_rms_deg": 2.5}, gravity=9.8036, field_intensity=0.46)  # fmt: skip
    from_api = session_options(rig, **{f.name: getattr(request, f.name) for f in options.options("api")})
    (tmp_path / "m.toml").write_text(GOOD)
    m = load_manifest(tmp_path / "m.toml")
    from_manifest = session_options(rig, **m.batch.session_options(), **m.vehicles[0].session_options())
    assert from_cli == from_api == from_manifest
    assert from_cli.expected_uid == 0x1234 and from_cli.thresholds == {"verify_rms_deg": 2.5}


@pytest.mark.parametrize(
    ("flag", "message"),
    [
        (["--gravity", "0"], "gravity: must be above 0, got 0.0"),
        (["--gravity", "980.665"], "gravity 980.665 m/s² is not one found on Earth's surface"),
        (["--expected-uid", "-1"], "expected uid: must be at least 0, got -1"),
        (["--fc-sysid", "300"], "fc sysid: must be below 256, got 300"),
    ],
)
def test_a_value_outside_its_option_s_range_is_the_same_usage_error_on_every_surface(
    flag, message, capsys, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    assert main(["calibrate", "--fc", "udp:14550", *flag]) == 2
    assert message in capsys.readouterr().err
    name = flag[0][2:].replace("-", "_")
    value = options.kind(next(f for f in options.options("cli") if f.name == name))(float(flag[1]))
    with pytest.raises(InputError, match=message):  # the same words for the API (400) and the fleet
        options.check(options.CalibrateOptions(fc="udp:14550", **{name: value}))


def test_malformed_flags_are_argparse_s_usage_error(capsys):
    for flag in (["--threshold", "verify_rms_deg"], ["--autopilot", "inav"], ["--gravity", "much"]):
        with pytest.raises(SystemExit) as exit_:
            _calibrate_parser().parse_args(["--fc", "udp:14550", *flag])
        assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "expected NAME=NUMBER" in err and "invalid choice" in err and "expected float, got 'much'" in err


def test_the_api_refuses_what_the_schema_refuses():
    with pytest.raises(Exception, match="greater than 0"):
        JobRequest(rig="r", gravity=0)
    with pytest.raises(Exception, match="less than 18446744073709551616"):
        JobRequest(rig="r", expected_uid=2**64)


def test_the_light_autopilot_names_are_the_registry_s():
    from mavcal.params import AUTOPILOT_NAMES
    from mavcal.params.autopilot import AUTOPILOTS

    assert AUTOPILOT_NAMES == tuple(AUTOPILOTS) and options.spec("autopilot").choices == ("auto", *AUTOPILOTS)


def test_threshold_names_and_numbers_are_checked_on_every_surface(tmp_path):
    """A misspelt threshold used to be ignored silently (the session read only its own names)."""
    with pytest.raises(InputError, match=r"thresholds: unknown name 'attitude_error_deg' \(known: verify_rms_deg"):
        options.check(options.CalibrateOptions(fc="udp:14550", thresholds={"attitude_error_deg": 2.0}))
    with pytest.raises(InputError, match=r"thresholds: verify_max_deg = -1.0 must be a positive number"):
        options.check(options.CalibrateOptions(fc="udp:14550", thresholds={"verify_max_deg": -1.0}))
    (tmp_path / "m.toml").write_text(GOOD.replace("verify_rms_deg = 2.5", "attitude_error_deg = 2.5"))
    with pytest.raises(InputError, match=r"m.toml: batch.thresholds: unknown name 'attitude_error_deg'"):
        load_manifest(tmp_path / "m.toml")
    (tmp_path / "m.toml").write_text(GOOD.replace("detect_timeout = 30", "detect_timeout = nan"))
    with pytest.raises(InputError, match=r"m.toml: batch.detect_timeout = nan must be a finite number"):
        load_manifest(tmp_path / "m.toml")
