"""The recipe schema: every built-in recipe loads; bad recipes fail before anything runs, naming the key and file."""

import pytest

from plume_rl.config import ConfigError, parse_overrides, to_dict
from plume_rl.training.recipe import RecipeConfig, available_recipes, load_recipe, recipe_dir


def test_builtin_recipes_load_with_the_papers_defaults():
    names = available_recipes()
    assert set(names) >= {"ddpg", "lstm_ddpg", "lstm_ddpg_paper", "lstm_ddpg_supervised", "ppo", "lstm_ppo"}
    for name in names:
        cfg = load_recipe(name)
        assert isinstance(cfg, RecipeConfig) and cfg.name == name
    paper = load_recipe("lstm_ddpg_paper")  # Algorithm 2 as the paper gives it (lstm_ddpg: the one that learns)
    o = paper.optim
    assert (o.lr_actor, o.lr_critic, o.gamma, o.batch_size) == (1e-5, 1e-4, 0.95, 32)
    assert (paper.model.actor_layers, paper.model.critic_layers) == (2, 3) and paper.recurrent
    sup = load_recipe("lstm_ddpg_supervised")
    assert sup.pretrain.enabled and sup.pretrain.expert == "surge-cast" and sup.pretrain.bc_steps > 0
    assert not load_recipe("ddpg").recurrent and load_recipe("ddpg").env.history > 0


def test_overrides_are_typed_and_nested():
    cfg = load_recipe("lstm_ddpg", ["optim.lr_actor=3e-4", "env.num_envs=4", "env.overrides.max_steps=100"])
    assert cfg.optim.lr_actor == 3e-4 and cfg.env.num_envs == 4 and cfg.env.overrides == {"max_steps": 100}
    assert parse_overrides(["a.b=1", "a.c=[1, 2]", "d=x"]) == {"a": {"b": 1, "c": [1, 2]}, "d": "x"}
    # the resolved config round-trips through plain data (it is saved with every run)
    data = to_dict(cfg)
    assert data["optim"]["lr_actor"] == 3e-4 and data["env"]["overrides"] == {"max_steps": 100}


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (["optim.lr_actr=1e-3"], "optim.lr_actr"),  # unknown key, named with its section
        (["colector.total_frames=5"], "colector"),
        (["optim.lr_actor=fast"], "optim.lr_actor"),  # wrong type
        (["optim.lr_actor=-1e-3"], "lr_actor must be > 0"),  # impossible value
        (["optim.gamma=1.5"], "gamma must be in"),
        (["optim.batch_size=500000"], "larger than replay.capacity"),
        (["exploration.kind=boltzmann"], "exploration.kind"),
        (["exploration.kind=ou", "exploration.correlation_steps=8"], "correlation_steps is for kind .plume_epsilon."),
        (["exploration.kind=ou", "exploration.eps_init=0.5"], "eps_init and eps_end are for kind .plume_epsilon."),
        (["exploration.eps_init=1.5"], r"eps_init must be in \[0, 1\]"),
        (["exploration.eps_init=0.01"], "eps_end must be <= eps_init"),
        (["algorithm=sac"], "algorithm"),
        (["seed=1099511627776"], "evaluation seeds"),
        (["env.num_envs=0"], "num_envs must be > 0"),
        (["env.overrides.max_stepz=3"], "max_stepz"),  # scenario overrides are checked against the scenario
        (["pretrain.episodes=5", "pretrain.expert=oracle"], "pretrain.expert"),
        (["optim"], "expected KEY=VALUE"),
        (["model.frame=egocentric"], "model.frame"),
        (["pretrain.bc_weight=-1"], "bc_weight must be"),
        (["env.train_reward.detect=0.1"], "train_reward.detect: unknown reward"),
        (["env.train_reward.found=big"], "train_reward.found must be a finite number"),
        (["env.extra_features=[ever_detcted]"], r"'env.extra_features' in .*unknown feature 'ever_detcted'"),
        (["env.extra_features=[ever_detected, ever_detected]"], "'ever_detected' is given twice"),
    ],
)
def test_bad_values_are_errors_naming_the_key(overrides, match):
    with pytest.raises(ConfigError, match=match):
        load_recipe("lstm_ddpg", overrides)


def test_n_steps_must_be_a_whole_number_of_steps():
    assert load_recipe("ddpg", ["replay.n_steps=3"]).replay.n_steps == 3
    for bad in ("0", "2.5"):
        with pytest.raises(ConfigError, match=r"'replay.n_steps' in .*(must be an integer >= 1|expected an integer)"):
            load_recipe("ddpg", [f"replay.n_steps={bad}"])


def test_training_rewards_merge_into_the_training_env_only():
    cfg = load_recipe("lstm_ddpg", ["env.overrides.reward.lost=-50", "env.train_reward.detection=0.1"])
    assert cfg.env.training_overrides() == {"reward": {"lost": -50, "detection": 0.1}}
    assert cfg.env.overrides == {"reward": {"lost": -50}}  # what the evaluations use
    assert load_recipe("lstm_ddpg").env.training_overrides() == {}


def test_validation_settings_are_the_validation_episodes_under_the_evaluations_rewards():
    cfg = load_recipe(
        "lstm_ddpg",
        [
            "env.overrides.reward.lost=-50",
            "env.train_reward.detection=0",
            "eval.interim_episodes=50",
            "eval.num_envs=25",
        ],
    )
    v = cfg.validation_settings()
    assert v["overrides"] == {"reward": {"lost": -50}}  # never the training env's train_reward
    assert (v["episodes"], v["seed"], v["num_envs"]) == (50, cfg.eval.validation_seed, 25)
    assert v["seed"] != cfg.eval.seed  # the test episodes stay unseen
    assert (v["history"], v["extra_features"], v["scenario"]) == (8, ("detection_offset",), "paper")
    assert v["workers"] == cfg.eval.workers == 2  # the shipped recipes run every evaluation's waves in 2 processes


def test_every_algorithm_takes_the_action_frame_and_a_bad_one_is_named():
    for recipe in ("ddpg", "lstm_ddpg", "ppo", "lstm_ppo"):
        assert load_recipe(recipe, ["model.frame=upflow"]).model.frame == "upflow"
        assert load_recipe(recipe, ["model.frame=absolute"]).model.frame == "absolute"
    with pytest.raises(ConfigError, match="model.frame"):
        load_recipe("ppo", ["model.frame=downflow"])


def test_missing_files_are_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="unknown recipe 'nope'"):
        load_recipe("nope")
    with pytest.raises(FileNotFoundError, match="scenario"):
        load_recipe("lstm_ddpg", ["scenario=atlantis"])
    with pytest.raises(FileNotFoundError, match="pretrain.demos"):
        load_recipe("lstm_ddpg_supervised", [f"pretrain.demos={tmp_path / 'no-demos'}"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nalgorithm: ddpg\noptim: {lr_actor: 1e-3, foo: 2}\n")
    with pytest.raises(ConfigError, match=r"'optim.foo' in .*bad.yaml"):
        load_recipe(bad)
    missing = tmp_path / "missing.yaml"
    missing.write_text("algorithm: ddpg\n")
    with pytest.raises(ConfigError, match="'name'.*required"):
        load_recipe(missing)


def test_recipe_paths_resolve_from_the_recipe_folder(tmp_path):
    (tmp_path / "demos").mkdir()
    (tmp_path / "demos" / "demos.json").write_text("{}")
    (tmp_path / "my.yaml").write_text("name: mine\nalgorithm: lstm_ddpg\npretrain: {demos: demos}\n")
    cfg = load_recipe(tmp_path / "my.yaml")
    assert cfg.demos_path() == tmp_path / "demos"


@pytest.mark.parametrize(
    ("recipe", "override", "key"),
    [
        ("ppo", "replay.capacity=5", "replay.capacity"),
        ("lstm_ppo", "exploration.kind=gaussian", "exploration.kind"),
        ("ppo", "pretrain.critic_steps=5", "pretrain.critic_steps"),
        ("ddpg", "replay.slice_len=8", "replay.slice_len"),
        ("lstm_ppo", "replay.slice_len=8", "replay.slice_len"),
        ("lstm_ddpg", "optim.ppo_epochs=2", "optim.ppo_epochs"),
        ("lstm_ddpg", "replay.n_steps=3", "replay.n_steps"),
        ("ppo", "model.privileged_critic=true", "model.privileged_critic"),
        ("ddpg", "model.shortcut=true", "model.shortcut"),
        ("ppo", "model.shortcut=true", "model.shortcut"),
        ("lstm_ppo", "model.heading_output=vector", "model.heading_output"),
        ("lstm_ppo", "optim.fused_adam=true", "optim.fused_adam"),
    ],
)
def test_a_key_the_algorithm_does_not_use_is_an_error(recipe, override, key):
    with pytest.raises(ConfigError, match=rf"'{key}' in .*not used by algorithm"):
        load_recipe(recipe, [override])


def test_a_privileged_critic_takes_no_demonstrations():
    assert load_recipe("ddpg", ["model.privileged_critic=true"]).model.privileged_critic
    with pytest.raises(ConfigError, match=r"'model.privileged_critic' in .*demonstrations carry no source offset"):
        load_recipe("ddpg", ["model.privileged_critic=true", "pretrain.episodes=10"])


def test_shared_plumes_are_for_the_training_env_only():
    cfg = load_recipe("lstm_ddpg", ["env.num_envs=8", "env.vehicles_per_plume=4"])
    assert cfg.env.training_overrides() == {"vehicles_per_plume": 4} and cfg.env.overrides == {}
    with pytest.raises(ConfigError, match="multiple of vehicles_per_plume"):
        load_recipe("lstm_ddpg", ["env.num_envs=6", "env.vehicles_per_plume=4"])
    # the demonstrations are collected in the training env: its batch must split into plumes too
    with pytest.raises(ConfigError, match=r"pretrain.num_envs \(6\) must be a multiple of env.vehicles_per_plume"):
        load_recipe("ppo", ["pretrain.episodes=6", "pretrain.num_envs=6"])
    assert load_recipe("ppo", ["pretrain.episodes=6", "pretrain.num_envs=8"]).pretrain.num_envs == 8


def test_fused_plume_loops_are_for_the_training_env_only(monkeypatch):
    cfg = load_recipe("lstm_ddpg", ["env.fused=true", "env.overrides.plume.spin_up=20"])
    assert cfg.env.training_overrides() == {"plume": {"spin_up": 20, "fused": True}}
    assert cfg.env.overrides == {"plume": {"spin_up": 20}}  # validation and the final evaluation
    import plume_rl.physics.fused

    monkeypatch.setattr(plume_rl.physics.fused, "AVAILABLE", False)
    with pytest.raises(ConfigError, match=r"'env.fused'.*needs Numba"):
        load_recipe("lstm_ddpg", ["env.fused=true"])


def test_fused_validation_plumes_leave_the_test_episodes_alone(monkeypatch):
    cfg = load_recipe("lstm_ddpg", ["eval.fused=true", "env.overrides.plume.spin_up=20"])
    assert cfg.validation_settings()["overrides"] == {"plume": {"spin_up": 20, "fused": True}}  # and the finalists
    assert cfg.env.overrides == {"plume": {"spin_up": 20}}  # the final evaluation: the protocol's test episodes
    assert cfg.env.training_overrides() == {"plume": {"spin_up": 20}}  # and the training env
    import plume_rl.physics.fused

    monkeypatch.setattr(plume_rl.physics.fused, "AVAILABLE", False)
    with pytest.raises(ConfigError, match=r"'eval.fused'.*needs Numba"):
        load_recipe("lstm_ddpg", ["eval.fused=true"])


@pytest.mark.parametrize("recipe", available_recipes())
def test_a_run_folder_loads_back_as_its_recipe(tmp_path, recipe):
    from plume_rl.runs import save_config

    cfg = load_recipe(recipe, ["seed=7"])
    save_config(tmp_path, to_dict(cfg))  # what `plume-rl train` saves in every run folder
    assert load_recipe(tmp_path) == cfg
    assert load_recipe(tmp_path / "config.yaml") == cfg
    again = load_recipe(tmp_path, ["seed=3", "optim.gamma=0.9"])
    assert (again.seed, again.optim.gamma, again.name) == (3, 0.9, cfg.name)


def test_a_run_folder_is_checked_like_a_recipe(tmp_path, monkeypatch):
    from plume_rl.runs import save_config

    with pytest.raises(FileNotFoundError, match="no config.yaml"):
        load_recipe(tmp_path)
    (tmp_path / "ddpg").mkdir()
    monkeypatch.chdir(tmp_path)  # a folder named like a built-in: the name is the built-in
    assert load_recipe("ddpg") == load_recipe(recipe_dir() / "ddpg.yaml")
    data = to_dict(load_recipe("ddpg"))
    data["replay"]["slice_len"] = 4  # an edited saved config: a key ddpg does not use, not at its default
    save_config(tmp_path, data)
    with pytest.raises(ConfigError, match=r"'replay.slice_len' in .*config.yaml.*not used by algorithm"):
        load_recipe(tmp_path)
    copied = tmp_path / "copy" / "config.yaml"
    copied.parent.mkdir()
    copied.write_text((tmp_path / "config.yaml").read_text().replace("slice_len: 4", "slice_len: 32"))
    assert load_recipe(copied).name == "ddpg"
