"""The fleet manifest: a documented TOML schema; anything malformed is an InputError naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from mavcal.errors import InputError
from mavcal.fleet.manifest import load_manifest

GOOD = """
[batch]
name = "line-3"
plan = "paper"
upload = false
store = "sqlite:///results.db"
mount = "prompt"
detect_timeout = 30
gravity = 9.8036
field_intensity = 0.46
[batch.thresholds]
verify_rms_deg = 2.5

[[rigs]]
name = "rig-a"
port = "/dev/ttyUSB0"
fc = "udpin:127.0.0.1:14550"

[[rigs]]
name = "rig-b"
config = "rig-b.toml"
fc = "udpin:127.0.0.1:14551"

[[vehicles]]
name = "quad-01"
uid = 0x1234
autopilot = "ardupilot"
rig = "rig-a"

[[vehicles]]
name = "quad-02"
connection = "udpin:127.0.0.1:14560"
signing_key_file = "keys/quad-02.key"
sysid = 7
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "fleet.toml"
    path.write_text(text)
    return path


def test_a_full_manifest_reads_with_paths_relative_to_it(tmp_path):
    m = load_manifest(write(tmp_path, GOOD))
    assert m.batch.name == "line-3" and m.batch.plan == "paper" and m.batch.upload is False
    assert m.batch.store == f"sqlite:///{(tmp_path / 'results.db').resolve()}"
    assert m.batch.mount == "prompt" and m.batch.detect_timeout == 30.0
    assert m.batch.thresholds == {"verify_rms_deg": 2.5}
    assert m.batch.out == tmp_path / "sessions"
    assert m.batch.gravity == 9.8036 and m.batch.field_intensity == 0.46
    assert [r.name for r in m.rigs] == ["rig-a", "rig-b"]
    assert m.rigs[0].port == "/dev/ttyUSB0" and m.rigs[0].config is None
    assert m.rigs[1].config == tmp_path / "rig-b.toml" and m.rigs[1].port is None
    assert m.vehicles[0].uid == 0x1234 and m.vehicles[0].rig == "rig-a"
    assert m.vehicles[1].uid is None and m.vehicles[1].autopilot == "auto"
    assert m.vehicles[1].connection == "udpin:127.0.0.1:14560"
    assert m.vehicles[1].signing_key_file == tmp_path / "keys" / "quad-02.key"
    assert m.vehicles[1].session_options()["signing_key_file"] == tmp_path / "keys" / "quad-02.key"
    assert m.vehicles[0].signing_key_file is None
    assert m.vehicles[1].sysid == 7 and m.vehicles[1].session_options()["fc_sysid"] == 7
    assert m.rig("rig-b").fc == "udpin:127.0.0.1:14551"


def test_defaults_need_only_rigs_and_vehicles(tmp_path):
    m = load_manifest(write(tmp_path, '[[rigs]]\nname="r"\nport="/dev/x"\nfc="udp:14550"\n[[vehicles]]\nname="v"\n'))
    assert m.batch.name == "fleet" and m.batch.plan == "fast" and m.batch.upload is True
    assert m.batch.mount == "detect" and m.batch.store == f"sqlite:///{(tmp_path / 'fleet.db').resolve()}"
    assert m.batch.gravity is None and m.batch.field_intensity is None


def test_an_absolute_or_server_store_url_is_kept(tmp_path):
    text = GOOD.replace("sqlite:///results.db", "postgresql+psycopg://u:p@db.example/mavcal")
    assert load_manifest(write(tmp_path, text)).batch.store == "postgresql+psycopg://u:p@db.example/mavcal"


@pytest.mark.parametrize(
    ("old", "new", "names"),
    [
        ('plan = "paper"', 'plan = "paper"\ncolour = 3', "colour"),
        ("upload = false", 'upload = "no"', "batch.upload"),
        ('mount = "prompt"', 'mount = "wait"', "batch.mount"),
        ("detect_timeout = 30", "detect_timeout = -1", "batch.detect_timeout"),
        ("gravity = 9.8036", "gravity = 0", "batch.gravity"),
        ("field_intensity = 0.46", 'field_intensity = "strong"', "batch.field_intensity"),
        ("verify_rms_deg = 2.5", 'verify_rms_deg = "big"', "thresholds.verify_rms_deg"),
        ('port = "/dev/ttyUSB0"', 'port = "/dev/ttyUSB0"\nconfig = "x.toml"', "rigs[0]"),
        ('fc = "udpin:127.0.0.1:14550"', "", "rigs[0].fc"),
        ('name = "rig-b"', 'name = "rig-a"', "rig-a"),
        ("uid = 0x1234", "uid = -5", "vehicles[0].uid"),
        ('autopilot = "ardupilot"', 'autopilot = "inav"', "vehicles[0].autopilot"),
        ('rig = "rig-a"', 'rig = "rig-z"', "vehicles[0].rig"),
        ('name = "quad-02"', 'name = "quad-01"', "quad-01"),
        ('name = "quad-02"', 'name = ""', "vehicles[1].name"),
    ],
)
def test_malformed_manifests_name_what_is_wrong(tmp_path, old, new, names):
    assert old in GOOD
    with pytest.raises(InputError, match=names.replace("[", r"\[").replace("]", r"\]")):
        load_manifest(write(tmp_path, GOOD.replace(old, new, 1)))


def test_no_rigs_is_refused(tmp_path):
    with pytest.raises(InputError, match="rigs: missing"):
        load_manifest(write(tmp_path, '[[vehicles]]\nname = "v"\n'))


def test_bad_toml_names_the_line(tmp_path):
    with pytest.raises(InputError, match=r"not valid TOML.*line 3"):
        load_manifest(write(tmp_path, '[batch]\nname = "x"\nplan = \n'))


def test_a_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="manifest .*nope.toml: cannot read"):
        load_manifest(tmp_path / "nope.toml")
