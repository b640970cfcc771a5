"""One TOML reader: rig config, plan files, fleet manifest and the bench's truth file word their errors alike."""

from __future__ import annotations

import pytest

from mavcal.errors import InputError
from mavcal.fleet.manifest import load_manifest
from mavcal.rig import config, plans
from mavcal.sim.truth import Truth

RIG = '[[rigs]]\nname = "r"\nport = "/dev/x"\nfc = "udp:14550"\n'


@pytest.mark.parametrize(
    ("load", "text", "message"),
    [
        (config.load, "[motion]\npoll_rate_hz = 'x'\n", r"rig\.toml: motion\.poll_rate_hz = 'x' must be float"),
        (load_manifest, "[batch]\ndetect_timeout = 'x'\n" + RIG, r"toml: batch\.detect_timeout = 'x' must be float"),
        (config.load, "[motion]\npoll_rate_hz = nan\n", r"rig\.toml: motion\.poll_rate_hz = nan must be a finite"),
        (load_manifest, "[batch]\ngravity = inf\n" + RIG, r"toml: batch\.gravity = inf must be a finite number"),
        (config.load, "[motion]\ncolour = 1\n", r"rig\.toml: unknown key motion\.colour \(allowed: "),
        (load_manifest, "[batch]\ncolour = 1\n" + RIG, r"rig\.toml: unknown key batch\.colour \(allowed: "),
        (load_manifest, RIG.replace('fc = "udp:14550"\n', ""), r"rig\.toml: rigs\[0\]\.fc: missing"),
        (config.load, "[bus\n", r"rig config .*rig\.toml: not valid TOML: .*line 1"),
        (load_manifest, "[bus\n", r"manifest .*rig\.toml: not valid TOML: .*line 1"),
        (plans.load, "[bus\n", r"plan file .*rig\.toml: not valid TOML: .*line 1"),
        (plans.load, b"\xff\xfe", r"plan file .*rig\.toml: not a text file"),
        (Truth.load, "[bus\n", r"truth file .*rig\.toml: not valid TOML: .*line 1"),
    ],
)  # fmt: skip
def test_every_format_names_the_file_the_key_and_the_value(tmp_path, load, text, message):
    path = tmp_path / "rig.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(InputError, match=message):
        load(path)
