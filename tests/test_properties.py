"""Property-based tests (hypothesis): scenario files, actions, partial-reset masks and recorded-plume arrays.

Bounded example counts and ``derandomize=True`` keep them in the fast tier and the same on every run.
"""

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import plume_rl
from plume_rl.config import ConfigError
from plume_rl.physics.recorded import load_recording

pytestmark = pytest.mark.usefixtures("one_thread")

PROPS = settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])

# ---------------------------------------------------------------------------------------------------- scenario files
#: Scenario keys with values that are clearly valid, and values that are clearly not (of the right or the wrong type).
POSITIVE = st.floats(min_value=0.2, max_value=2.0)
BAD_NUMBER = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, "fast", None, [1.0]]), st.floats(max_value=-1e-3)
)
KEYS = {
    ("dt",): (st.sampled_from([0.5, 1.0, 2.0]), BAD_NUMBER),  # release_rate * dt: whole filaments per step
    ("vehicle_speed",): (POSITIVE, BAD_NUMBER),
    ("max_steps",): (st.integers(5, 50), st.sampled_from([0, -3, 2.5, "many", math.nan])),
    ("lost_after",): (st.floats(5.0, 100.0), BAD_NUMBER),
    ("success_radius",): (st.floats(0.5, 5.0), BAD_NUMBER),
    ("flow", "speed"): (POSITIVE, st.sampled_from([math.nan, math.inf, "x", None])),
    ("plume", "release_rate"): (
        st.sampled_from([2.0, 4.0, 10.0, 20.0]),
        st.sampled_from([math.nan, math.inf, -2.0, 0.0, 1e15, "a"]),
    ),
    ("plume", "max_age"): (st.floats(10.0, 80.0), BAD_NUMBER),
    ("sensor", "threshold"): (st.floats(1e-4, 1.0), st.sampled_from([math.nan, math.inf, -1.0, "low"])),
}


@st.composite
def scenario_overrides(draw):
    """``(overrides, bad keys)``: a random subset of :data:`KEYS` with valid values; half the cases break 1-2 keys."""
    over: dict = {}
    bad = []
    broken = set(draw(st.lists(st.sampled_from(sorted(KEYS)), max_size=2))) if draw(st.booleans()) else set()
    for key, (good_values, bad_values) in KEYS.items():
        choice = "bad" if key in broken else draw(st.sampled_from(["skip", "good"]))
        if choice == "skip":
            continue
        value = draw(good_values if choice == "good" else bad_values)
        node = over
        for part in key[:-1]:
            node = node.setdefault(part, {})
        node[key[-1]] = value
        if choice == "bad":
            bad.append(".".join(key))
    return over, bad


@PROPS
@given(scenario_overrides())
def test_scenario_files_build_and_step_or_name_a_bad_key(case):
    over, bad = case
    event("invalid scenario" if bad else "valid scenario")  # both kinds show in --hypothesis-show-statistics
    doc = over  # overrides of the shipped `steady`, written out as a whole scenario file
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "random.yaml"
        base = yaml.safe_load((Path(plume_rl.__file__).parent / "scenarios" / "steady.yaml").read_text())
        merged = _merge(base, doc)
        path.write_text(yaml.safe_dump(merged))
        try:
            env = plume_rl.make_env(path, num_envs=2, seed=0, plume={"spin_up": 5.0})
        except ConfigError as e:
            assert bad, f"a valid scenario was refused: {e}"
            assert any(k.split(".")[-1] in str(e) for k in bad), f"{e} names none of {bad}"
            return
        assert not bad, f"bad values {bad} were accepted"
        td = env.reset()
        for _ in range(3):
            td["action"] = torch.zeros(2, 1)
            _, td = env.step_and_maybe_reset(td)
        assert torch.isfinite(td["position"]).all() and torch.isfinite(td["concentration"]).all()


def _merge(base, over):
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


# ---------------------------------------------------------------------------------------------------- actions
FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32), st.floats(-10.0, 10.0, width=32))


@pytest.fixture(scope="module")
def env4():
    return plume_rl.make_env("steady", num_envs=4, seed=0, plume={"spin_up": 5.0})


@PROPS
@given(st.lists(FLOATS, min_size=4, max_size=4))
def test_any_action_either_steps_with_finite_state_or_is_refused_naming_its_rows(env4, values):
    td = env4.reset()
    action = torch.tensor(values, dtype=torch.float32).reshape(4, 1)
    td["action"] = action
    bad = [i for i, v in enumerate(action.flatten().tolist()) if not math.isfinite(v)]
    if bad:
        with pytest.raises(ValueError, match=r"row\(s\) " + ", ".join(map(str, bad)) + " of 4"):
            env4.step(td.clone())
        td["action"] = torch.zeros(4, 1)  # the env is still usable
    out = env4.step(td)["next"]
    assert torch.isfinite(out["position"]).all() and torch.isfinite(out["concentration"]).all()


# ---------------------------------------------------------------------------------------------------- partial resets
STILL = {
    "flow": {"kind": "uniform", "speed": 1.0, "direction_deg": [0.0, 0.0]},
    "plume": {"dispersion": 0.0, "spin_up": 20.0, "max_age": 40.0},
    "lost_after": 500.0,
}


@settings(max_examples=12, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(1, 8), st.lists(st.booleans(), min_size=3, max_size=3)), min_size=1, max_size=3))
def test_partial_resets_leave_the_other_rows_as_if_nothing_happened(resets):
    """Rows outside a reset mask continue exactly as in a run without resets (deterministic physics)."""
    plain = plume_rl.make_env("steady", 3, seed=4, spare_plumes=0, **STILL)
    mixed = plume_rl.make_env("steady", 3, seed=4, spare_plumes=0, **STILL)
    a, b = plain.reset(), mixed.reset()
    touched = torch.zeros(3, dtype=torch.bool)
    at = {step: torch.tensor(mask) for step, mask in resets}
    for step in range(1, 10):
        a = plain.step(a.set("action", torch.full((3, 1), 0.5)))["next"]
        b = mixed.step(b.set("action", torch.full((3, 1), 0.5)))["next"]
        if step in at:
            mask = at[step]
            b = mixed.reset(b.clone().set("_reset", mask.unsqueeze(-1)))
            assert (b["time"][mask] == 0).all()
            touched |= mask
        keep = ~touched
        torch.testing.assert_close(b["position"][keep], a["position"][keep], rtol=0, atol=0)
        torch.testing.assert_close(b["concentration"][keep], a["concentration"][keep], rtol=0, atol=0)


# ---------------------------------------------------------------------------------------------------- recordings
@st.composite
def recordings(draw):
    """Arrays of a recorded plume, valid by construction or broken in one drawn way: ``(arrays, broken)``."""
    t, ny, nx = draw(st.integers(2, 4)), draw(st.integers(2, 5)), draw(st.integers(2, 5))
    rng = np.random.default_rng(draw(st.integers(0, 1000)))
    arrays = {
        "c": rng.random((t, ny, nx)).astype(np.float32),
        "u": rng.normal(1.0, 0.1, (t, ny, nx)).astype(np.float32),
        "v": rng.normal(0.0, 0.1, (t, ny, nx)).astype(np.float32),
        "origin": np.array([0.0, 0.0]),
        "spacing": np.array([1.0, 1.0]),
        "dt": np.array(1.0),
        "source": np.array([0.5, 0.5]),
    }
    fault = draw(
        st.sampled_from(
            [None, "missing", "nan", "shape", "int", "frames", "spacing", "dt", "dt_vector", "string", "ndim"]
        )
    )
    key = draw(st.sampled_from(["c", "u", "v"]))
    if fault == "missing":
        del arrays[draw(st.sampled_from(sorted(arrays)))]
    elif fault == "nan":
        arrays[key].flat[0] = draw(st.sampled_from([np.nan, np.inf]))
    elif fault == "shape":
        arrays[key] = arrays[key][:, :, :1] if nx > 1 else arrays[key][:1]
    elif fault == "int":
        arrays[key] = arrays[key].astype(np.int32)
    elif fault == "frames":
        for k in ("c", "u", "v"):
            arrays[k] = arrays[k][:1]
    elif fault == "spacing":
        arrays["spacing"] = np.array([draw(st.sampled_from([0.0, -1.0])), 1.0])
    elif fault == "dt":
        arrays["dt"] = np.array(draw(st.sampled_from([0.0, -1.0, np.nan])))
    elif fault == "dt_vector":
        arrays["dt"] = np.array([1.0, 2.0])
    elif fault == "string":
        arrays["origin"] = np.array(["a", "b"])
    elif fault == "ndim":
        arrays[key] = arrays[key][0]
    return arrays, fault


@PROPS
@given(recordings())
def test_recorded_arrays_load_or_are_refused_with_a_value_error(case):
    arrays, fault = case
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rec.npz"
        np.savez(path, **arrays)
        if fault is None:
            rec = load_recording(path)
            assert rec.c.shape == arrays["c"].shape and rec.dt == 1.0
        else:
            with pytest.raises(ValueError, match=str(path)):
                load_recording(path)
