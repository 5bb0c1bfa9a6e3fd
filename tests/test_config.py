"""The shared config helpers: the one loader, the one value check, plain data for JSON and YAML."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import yaml

from plume_rl.config import ConfigError, available_configs, check, from_dict, load_config, to_jsonable


@dataclass(frozen=True)
class _Inner:
    rate: float = 1.0

    def __post_init__(self) -> None:
        check("rate", self.rate, gt=0, le=1)


@dataclass(frozen=True)
class _Schema:
    name: str = "x"
    inner: _Inner = field(default_factory=_Inner)
    base_dir: str = "."


@pytest.mark.parametrize(
    ("bounds", "value", "message"),
    [
        ({"gt": 0}, -1, "v must be > 0, got -1"),
        ({"ge": 0}, -0.5, "v must be >= 0, got -0.5"),
        ({"gt": 0, "le": 1}, 1.5, "v must be in (0, 1], got 1.5"),
        ({"ge": 0, "lt": 1 << 20}, 1 << 20, "v must be in [0, 2**20), got 1048576"),
        ({"one_of": ("a", "b")}, "c", "v must be 'a' or 'b', got 'c'"),
        ({"ge": 0, "lt": 1, "note": "(why)"}, 2, "v must be in [0, 1) (why), got 2"),
    ],
)
def test_check_names_the_rule_and_the_value(bounds, value, message):
    with pytest.raises(ValueError) as err:
        check("v", value, **bounds)
    assert str(err.value) == message
    check("v", 0.5 if "one_of" not in bounds else "a", **bounds)  # a good value passes


def test_load_config_by_name_or_path_with_base_dir_and_overrides(tmp_path: Path):
    (tmp_path / "mine.yaml").write_text(yaml.safe_dump({"name": "mine", "inner": {"rate": 0.5}}))
    assert available_configs(tmp_path) == ["mine"]
    cfg, source = load_config(_Schema, "mine", search_dir=tmp_path, what="thing")
    assert cfg == _Schema("mine", _Inner(0.5), str(tmp_path.resolve())) and source == str(tmp_path / "mine.yaml")
    cfg, source = load_config(_Schema, tmp_path / "mine.yaml", search_dir=".", what="thing", overrides=["inner.rate=1"])
    assert cfg.inner.rate == 1.0 and source.endswith("(with overrides ['inner.rate=1'])")
    again, _ = load_config(_Schema, cfg, search_dir=".", what="thing", overrides={"name": "again"})
    assert again.name == "again" and again.base_dir == cfg.base_dir
    bad_rate = r"'inner.rate' in .*mine.yaml \(with overrides \['inner'\]\): rate must be in"
    with pytest.raises(ConfigError, match=bad_rate):
        load_config(_Schema, "mine", search_dir=tmp_path, what="thing", overrides={"inner": {"rate": 2}})
    with pytest.raises(FileNotFoundError, match=r"unknown thing 'nope': not a built-in \(mine\)"):
        load_config(_Schema, "nope", search_dir=tmp_path, what="thing")
    (tmp_path / "bad.yaml").write_text("base_dir: /elsewhere\n")
    with pytest.raises(ConfigError, match="'base_dir' in .*bad.yaml: unknown key"):
        load_config(_Schema, "bad", search_dir=tmp_path, what="thing")


def test_to_jsonable_makes_plain_data():
    data = {"cfg": from_dict(_Schema, {}), 1: (np.float64(0.5), np.int64(3)), "p": Path("a/b"), "x": math.nan}
    plain = to_jsonable(data)
    assert plain["cfg"] == {"name": "x", "inner": {"rate": 1.0}, "base_dir": "."} and plain["1"] == [0.5, 3]
    assert type(plain["1"][1]) is int and plain["p"] == "a/b" and math.isnan(plain["x"])
    assert to_jsonable(data, finite=True)["x"] is None
    assert to_jsonable({"o": object}, default=str) == {"o": str(object)}
    json.dumps(to_jsonable(data, finite=True), allow_nan=False)
