"""Scenario files: the built-ins load, bad files fail loudly and name the key and the file."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

import plume_rl
from plume_rl.config import ConfigError
from plume_rl.envs.scenario import available_scenarios, load_scenario


def write(tmp_path: Path, data) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


def test_builtins_load_and_paper_is_the_default():
    assert set(available_scenarios()) >= {"paper", "steady", "meander"}
    for name in available_scenarios():
        sc = load_scenario(name)
        assert sc.name == name and sc.description
    sc = load_scenario()
    assert sc.name == "paper"
    assert sc.region == (0.0, 100.0, 0.0, 100.0) and sc.dt == 1.0 and sc.vehicle_speed == 1.0
    assert sc.plume.release_rate * sc.dt == 10.0 and sc.success_radius == 2.0
    assert (sc.reward.detection, sc.reward.no_detection, sc.reward.found, sc.reward.lost, sc.reward.out) == (
        1.0,
        0.0,
        100.0,
        -100.0,
        -100.0,
    )
    assert sc.flow.kind == "farrell"
    assert load_scenario("steady").flow.kind == "uniform"


def test_overrides_merge_nested_sections():
    sc = load_scenario("paper", max_steps=50, flow={"speed": 0.5})
    assert sc.max_steps == 50 and sc.flow.speed == 0.5 and sc.flow.kind == "farrell"


def test_a_copied_file_loads_by_path(tmp_path):
    src = Path(plume_rl.envs.scenario.scenario_dir()) / "paper.yaml"
    path = tmp_path / "mine.yaml"
    path.write_text(src.read_text())
    assert load_scenario(path).name == "paper"


@pytest.mark.parametrize(
    "data, key",
    [
        ({"max_stepz": 3}, "max_stepz"),
        ({"flow": {"sped": 1.0}}, "flow.sped"),
        ({"reward": {"found": "lots"}}, "reward.found"),
        ({"max_steps": 2.5}, "max_steps"),
        ({"flow": {"kind": "laminar"}}, "flow.kind"),
        ({"flow": {"grid": [21]}}, "flow.grid"),
        ({"sensor": {"threshold": True}}, "sensor.threshold"),
        ({"plume": "filaments"}, "plume"),
        ({"dt": -1.0}, "dt"),
        ({"plume": {"model": "recorded"}}, "plume.path"),
    ],
    ids=[
        "unknown",
        "unknown-nested",
        "type",
        "int",
        "literal",
        "tuple-len",
        "bool",
        "section",
        "negative",
        "required",
    ],
)
def test_bad_files_name_key_and_file(tmp_path, data, key):
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert key in msg and str(path) in msg, msg


def test_not_yaml_and_not_a_mapping(tmp_path):
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(write(tmp_path, "a: [1, 2"))
    with pytest.raises(ConfigError, match="mapping"):
        load_scenario(write(tmp_path, "- 1\n- 2\n"))


def test_missing_file_and_unknown_name():
    with pytest.raises(FileNotFoundError, match="nope.yaml"):
        load_scenario("nope.yaml")
    with pytest.raises(FileNotFoundError, match="unknown scenario 'nope'"):
        load_scenario("nope")


def test_unstable_flow_step_is_rejected_before_work(tmp_path):
    path = write(tmp_path, {"flow": {"kind": "farrell", "substeps": 1}})
    with pytest.raises(ConfigError, match="stability limit"):
        plume_rl.make_env(path, 1)


def test_bad_release_rate_is_rejected(tmp_path):
    path = write(tmp_path, {"plume": {"release_rate": 2.5}})
    with pytest.raises(ConfigError, match="whole number"):
        plume_rl.make_env(path, 1)


def test_override_errors_name_the_key():
    with pytest.raises(ConfigError, match="vehicle_sped"):
        plume_rl.make_env("paper", 1, vehicle_sped=2.0)
