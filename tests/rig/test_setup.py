"""`mavcal rig setup`: a factory-default bus (three servos, all ID 1 at 57600; each one a separate
../shared/sitl/dxl_emu.py, plugged in as the prompts say) ends with IDs 1-3 and a config `rig check`
accepts; on the bench (IDs set already) it records the pose the plate stands in as zero."""

from __future__ import annotations

import subprocess
import sys

import pytest
import tomli_w
from bus_hub import BusHub

from mavcal.cli import main
from mavcal.errors import RigError
from mavcal.rig import config, discovery
from mavcal.rig.setup import run_setup
from mavcal.service.simproc import run_bench


@pytest.fixture
def factory_bus():
    hub = BusHub(["yaw", "pitch", "roll"])
    hub.connect_only("yaw", "pitch", "roll")  # out of the box: all three on the bus, all ID 1
    yield hub
    hub.close()


def _person(hub: BusHub, prompts: list[str]):
    """Answers each prompt by plugging in what it asks for."""

    def ask(prompt: str) -> str:
        prompts.append(prompt)
        if "ONLY the" in prompt:
            hub.connect_only(prompt.split("ONLY the ")[1].split()[0])
        else:
            hub.connect_only("yaw", "pitch", "roll")
        return ""

    return ask


@pytest.mark.parametrize("baud", [57600, 1_000_000])
def test_factory_default_bus_ends_with_ids_1_to_3_and_a_config_rig_check_accepts(
    factory_bus, tmp_path, monkeypatch, baud
):
    prompts: list[str] = []
    said: list[str] = []
    path = tmp_path / "station" / "rig.toml"
    run_setup(factory_bus.path, baud, path, _person(factory_bus, prompts), said.append)
    assert [p.split(" servo")[0] for p in prompts[:3]] == [
        "Connect ONLY the yaw",
        "Connect ONLY the pitch",
        "Connect ONLY the roll",
    ]
    assert f"pitch: ID 1 at 57600 baud -> ID 2 at {baud} baud" in said
    assert f"roll: ID 1 at 57600 baud -> ID 3 at {baud} baud" in said
    cfg = config.load(path)
    assert (cfg.port, cfg.baud, list(cfg.ids())) == (factory_bus.path, baud, [3, 2, 1])
    assert main(["rig", "check", "--rig-config", str(path)]) == 0
    monkeypatch.setenv("MAVCAL_RIG_PORTS", factory_bus.path)  # and a scan now finds it at its new baud
    assert (discovery.resolve().config.port, discovery.resolve().config.baud) == (factory_bus.path, baud)


def test_setup_again_moves_a_set_up_rig_to_another_baud(factory_bus, tmp_path):
    path = tmp_path / "rig.toml"
    run_setup(factory_bus.path, 57600, path, _person(factory_bus, []), lambda line: None)
    prompts: list[str] = []
    said: list[str] = []
    run_setup(factory_bus.path, 1_000_000, path, _person(factory_bus, prompts), said.append)
    assert "baud rate 57600 -> 1000000" in said and f"replacing the rig config {path}" in said
    assert len(prompts) == 1 and prompts[0].startswith("Torque is off")  # only the zero pose is asked for
    assert config.load(path).baud == 1_000_000
    assert main(["rig", "check", "--no-motion", "--rig-config", str(path)]) == 0


def test_two_factory_servos_at_once_collide_and_setup_says_to_connect_one(factory_bus, tmp_path):
    def ask(prompt: str) -> str:
        factory_bus.connect_only("yaw", "pitch")  # both still ID 1: their answers garble each other
        return ""

    with pytest.raises(RigError, match="is the yaw servo connected, powered and alone on the bus"):
        run_setup(factory_bus.path, 57600, tmp_path / "rig.toml", ask, lambda line: None)
    assert not (tmp_path / "rig.toml").exists()


def test_a_servo_that_is_not_there_is_named_and_nothing_is_written(factory_bus, tmp_path):
    def ask(prompt: str) -> str:
        factory_bus.connect_only(*(["yaw"] if "yaw" in prompt else []))  # then nothing: pitch never comes
        return ""

    with pytest.raises(RigError, match="no servo answered on .* is the pitch servo connected, powered"):
        run_setup(factory_bus.path, 57600, tmp_path / "rig.toml", ask, lambda line: None)
    assert not (tmp_path / "rig.toml").exists()


def test_setup_on_the_bench_records_the_pose_as_zero_and_rig_check_finds_the_station_config(tmp_path):
    truth = tmp_path / "truth.toml"
    pose_deg = {"roll": 4.0, "pitch": -3.0, "yaw": 20.0}  # where the user left the plate
    truth.write_text(tomli_w.dumps({"rig": {axis: {"initial_deg": deg} for axis, deg in pose_deg.items()}}))
    env_station = tmp_path / "station" / "rig.toml"
    env = {"MAVCAL_RIG_CONFIG": str(env_station)}
    with run_bench(truth=truth, workdir=tmp_path, speedup=5.0) as bench:
        setup = _mavcal(["rig", "setup", "--rig", bench.serial], env, answers="\n")
        assert setup.returncode == 0, setup.stderr
        assert "three XL330 answer as IDs 1-3 at 57600 baud: their IDs are set already" in setup.stdout
        check = _mavcal(["rig", "check"], env)
    assert check.returncode == 0, check.stderr
    assert f"rig: the station's rig config {env_station}" in check.stdout
    zeros = config.load(env_station).zeros()
    expected = [round(2048 + pose_deg[a] / 360 * 4096) for a in ("roll", "pitch", "yaw")]
    assert list(zeros) == expected


def _mavcal(args: list[str], env: dict[str, str], answers: str = "") -> subprocess.CompletedProcess:
    import os

    return subprocess.run(
        [sys.executable, "-m", "mavcal", *args],
        input=answers,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **env},
    )
