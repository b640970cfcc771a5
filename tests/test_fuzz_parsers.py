"""Seeded mutation fuzz of every file mavcal reads: a mutated file is read or refused with a MavcalError
naming the file; never a traceback, never a hang.

Each parser gets a valid seed file and a time budget (FUZZ_SECONDS, 2 s each by default); mutations are
byte-level (flips, cuts, splices) and field-aware (a value replaced by nan, inf, 1e39, a 400-digit hex,
'²', a wrong type, a deep or huge structure, an unknown key). The seed is printed on failure.
"""

from __future__ import annotations

import json
import os
import random
import signal
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from mavcal.errors import MavcalError
from mavcal.fleet.manifest import load_manifest
from mavcal.params import files
from mavcal.rig import config as rig_config
from mavcal.rig import plans
from mavcal.service.bundle import load_rig_log
from mavcal.service.records import CalibrationRecord
from mavcal.sim.truth import Truth
from mavcal.sim.virtual_bench import load_truth

SECONDS = float(os.environ.get("FUZZ_SECONDS", "2"))
HANG_S = 10.0  #: one read taking longer than this is a hang

NASTY_TEXT = [
    "nan", "inf", "-inf", "1e39", "-1e39", "1e-400", "0x" + "f" * 400, "9" * 400, "²", "\udcff", "\x00",
    "\t", "\n", ",", "=", '"', "'", "[", "]", "{", "}", "[[", "#", "-0", "0x", "true", "null", "\\u0000",
    "[" * 2000, "{\"a\":" * 2000,
]  # fmt: skip
NASTY_VALUES = [
    float("nan"), float("inf"), -float("inf"), 1e39, -1e39, 10**400, -(10**400), int("f" * 400, 16), "²", "",
    True, None, [], {}, [[[]]], "x" * 100_000, list(range(10_000)), {"unknown_key": 1}, -1, 0, 2**64, 0.5,
]  # fmt: skip


def _mutate_bytes(rng: random.Random, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(6)
        i = rng.randrange(len(b) + 1)
        if op == 0 and b:
            b[min(i, len(b) - 1)] = rng.randrange(256)
        elif op == 1:
            del b[i : i + rng.randint(1, 16)]
        elif op == 2:
            j = rng.randrange(len(b) + 1)
            b[i:i] = b[j : j + rng.randint(1, 32)]
        elif op == 3:
            b[i:i] = rng.choice(NASTY_TEXT).encode("utf-8", "surrogateescape")
        elif op == 4:
            b[i:i] = bytes([rng.choice([0xFF, 0xFE, 0xC3, 0x80, 0xFD])])
        else:
            b = b[:i]
    return bytes(b)


def _mutate_tree(rng: random.Random, tree):
    """A copy of a JSON/TOML tree with one node replaced, one key added or one key dropped."""
    tree = json.loads(json.dumps(tree))
    paths: list[tuple] = []

    def walk(node, path):
        paths.append(path)
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, path + (k,))
        elif isinstance(node, list):
            for k, v in enumerate(node[:20]):
                walk(v, path + (k,))

    walk(tree, ())
    path = rng.choice(paths)
    parent = tree
    for k in path[:-1]:
        parent = parent[k]
    value = rng.choice(NASTY_VALUES)
    if not path:
        return value if rng.random() < 0.2 else tree
    op = rng.randrange(3)
    if op == 0:
        parent[path[-1]] = value
    elif op == 1 and isinstance(parent, dict):
        parent[rng.choice(["zz_unknown", str(path[-1]) + "x", "ＫＥＹ"])] = value
    elif isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return tree


def _toml_text(tree) -> bytes:
    try:
        return tomli_w.dumps(_tomlable(tree)).encode()
    except Exception:  # noqa: BLE001 - a tree TOML cannot hold (tomli_w fails in several ways): an empty file
        return b""


def _tomlable(node):
    if isinstance(node, dict):
        return {str(k): _tomlable(v) for k, v in node.items() if v is not None}
    if isinstance(node, list):
        return [_tomlable(v) for v in node if v is not None]
    return node


def _json_text(tree) -> bytes:
    return json.dumps(tree).encode()


class _Hang(Exception):
    pass


def _on_alarm(signum, frame):
    raise _Hang()


def fuzz(tmp_path: Path, name: str, seed: bytes, read: Callable[[Path], object], tree=None, dump=None, names=()) -> int:
    """Read mutants of ``seed`` for SECONDS; returns how many were tried. Fails on the first crash.
    A refusal must name the file (or one of ``names``: the file it points to)."""
    rng = random.Random(zlib.crc32(name.encode()))  # the same mutants on every run
    path = tmp_path / name
    path.write_bytes(seed)
    read(path)  # the seed itself is valid
    tried, end = 0, time.monotonic() + SECONDS
    old = signal.signal(signal.SIGALRM, _on_alarm)
    try:
        while time.monotonic() < end:
            if tree is not None and rng.random() < 0.5:
                data = dump(_mutate_tree(rng, tree))
            else:
                data = _mutate_bytes(rng, seed)
            path.write_bytes(data)
            tried += 1
            signal.setitimer(signal.ITIMER_REAL, HANG_S)
            try:
                read(path)
            except MavcalError as exc:
                named = any(n in str(exc) for n in (path.name, *names))
                assert named, f"{name}: the error does not name the file: {exc}\ninput: {data[:300]!r}"
                assert "\n" not in str(exc).strip(), f"{name}: a multi-line error: {exc!r}"
                assert len(str(exc)) < 2000, f"{name}: the error echoes the input ({len(str(exc))} chars)"
            except _Hang:
                pytest.fail(f"{name}: no answer within {HANG_S} s on input {data[:300]!r}")
            except Exception as exc:
                (tmp_path / "crash.bin").write_bytes(data)
                raise AssertionError(f"{name}: {type(exc).__name__}: {exc} on input {data[:300]!r}") from exc
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
    finally:
        signal.signal(signal.SIGALRM, old)
    return tried


PARAMS = {"INS_ACCOFFS_X": 0.0123, "INS_ACC_ID": 2753028, "COMPASS_DIA_X": 1.0, "SYSID_THISMAV": 1}
TYPES = {"INS_ACCOFFS_X": 9, "INS_ACC_ID": 6, "COMPASS_DIA_X": 9, "SYSID_THISMAV": 2}


@pytest.mark.parametrize("suffix", [".param", ".parm", ".params", ".json"])
def test_parameter_files(tmp_path, suffix):
    fmt = files.SUFFIX[suffix]
    seed = files.dumps(PARAMS, fmt, TYPES).encode()
    tree = json.loads(seed) if fmt == "json" else None
    assert fuzz(tmp_path, "backup" + suffix, seed, files.read, tree, _json_text) > 10


def test_rig_config(tmp_path):
    tree = rig_config.RigConfig().to_toml()
    assert fuzz(tmp_path, "rig.toml", _toml_text(tree), rig_config.load, tree, _toml_text) > 10


def test_plan_file(tmp_path):
    tree = plans.to_dict(plans.fast_plan())
    assert fuzz(tmp_path, "plan.toml", _toml_text(tree), plans.load, tree, _toml_text) > 10


def test_truth_file(tmp_path):
    tree = Truth.default(seed=3).to_dict()
    assert fuzz(tmp_path, "truth.toml", _toml_text(tree), lambda p: load_truth(str(p), None), tree, _toml_text) > 10


MANIFEST = {
    "batch": {"name": "line", "plan": "fast", "detect_timeout": 30.0, "thresholds": {"verify_rms_deg": 2.5}},
    "rigs": [{"name": "rig-a", "port": "/dev/ttyUSB0", "fc": "udpin:127.0.0.1:14550"}],
    "vehicles": [{"name": "quad-01", "uid": 0x1234, "autopilot": "ardupilot", "rig": "rig-a"}],
}


def test_fleet_manifest(tmp_path):
    assert fuzz(tmp_path, "fleet.toml", _toml_text(MANIFEST), load_manifest, MANIFEST, _toml_text) > 10


def _tlog_seed() -> bytes:
    from mavcal.mavlink_bridge._mav import mavutil

    mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out, t = bytearray(), 1_700_000_000.0
    for i in range(60):
        t += 0.01
        if i % 20 == 0:
            msg = mavutil.mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3)
        else:
            msg = mavutil.mavlink.MAVLink_raw_imu_message(i * 10_000, 1, 2, 4096, 3, 4, 5, 6, 7, 8, 0, 25)
        out += int(t * 1e6).to_bytes(8, "big") + msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256  # pack() alone does not count (send() does)
    return bytes(out)


def _replay(path: Path):
    from mavcal.mavlink_bridge import replay

    rep = replay(path)
    if rep.count("acc", 0):
        rep.series("acc", 0)
    return rep


def test_tlog_replay(tmp_path):
    assert fuzz(tmp_path, "calibration.tlog", _tlog_seed(), _replay) > 10


def test_rig_log_npz(tmp_path):
    n = 20
    path = tmp_path / "seed.npz"
    np.savez_compressed(
        path, wall_offset=np.float64(1.0), t_host=np.arange(n, dtype=float), joints=np.zeros((n, 3)),
        joint_rates=np.zeros((n, 3)), moving=np.zeros(n, bool), segment=np.zeros(n, int), t_servo=np.arange(n) * 1.0,
    )  # fmt: skip
    assert fuzz(tmp_path, "rig_calibration.npz", path.read_bytes(), load_rig_log) > 10


CALIBRATION = {
    "format_version": 2,
    "autopilot": "ardupilot",
    "sensors": {"acc0": {"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "b": [0.1, 0.2, 0.3], "sigma_b": [1e-3] * 3}},
    "warnings": [],
    "projection": {"values": {"INS_ACCOFFS_X": 0.1}, "reboot": [], "losses": [], "notes": []},
}


def test_calibration_json(tmp_path):
    tree = json.loads(json.dumps(CALIBRATION))
    tree["format_version"] = CalibrationRecord().to_dict()["format_version"]
    assert fuzz(tmp_path, "calibration.json", _json_text(tree), CalibrationRecord.read, tree, _json_text) > 10


def _bundle(tmp_path: Path) -> Path:
    from mavcal.service.bundle import write_json

    bundle = tmp_path / "bundle"
    bundle.mkdir()
    (bundle / "params").mkdir()
    files.write(bundle / "params" / "backup.json", PARAMS, types=TYPES)
    manifest = {
        "fc": "udp:127.0.0.1:14550", "backup": "backup.json", "identity": {"autopilot": "ardupilot", "sysid": 1},
        "options": {"gravity": 9.80665, "field_intensity": 0.5},
    }  # fmt: skip
    write_json(bundle / "manifest.json", manifest)
    write_json(bundle / "calibration.json", CalibrationRecord.from_dict(CALIBRATION | {"format_version": 2}))
    verification = {"maneuvers": [{"name": "roll", "ekf_before": {"rms_deg": 1.0, "max_deg": 2.0}}]}
    write_json(bundle / "verification.json", verification)
    return bundle


@pytest.mark.parametrize("name", ["manifest.json", "verification.json"])
def test_bundle_json_in_fit_and_report(tmp_path, name):
    """`mavcal fit` and `mavcal report` read the bundle's JSON files through their CLI commands."""
    from mavcal.service.report import build_report
    from mavcal.service.session import refit

    bundle = _bundle(tmp_path)
    seed = (bundle / name).read_bytes()
    tree = json.loads(seed)

    def read(path: Path):
        (bundle / name).write_bytes(path.read_bytes())
        try:
            if name == "manifest.json":
                refit(bundle)  # stops at the missing recordings once the manifest is read
            build_report(bundle)
        except MavcalError as exc:
            if "phase is missing" not in str(exc):
                raise

    assert fuzz(tmp_path, name, seed, read, tree, _json_text, names=(str(bundle),)) > 3
