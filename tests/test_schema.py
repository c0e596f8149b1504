"""The typed config schema: defaults once (equal to the documented YAML), unknown keys and wrong types
rejected with the key named, numbers finite and in range, every shipped config valid."""

import math

import pytest
import yaml

from cirl_rl.core.config import CONFIG_DIR, ConfigError, load_config
from cirl_rl.core.schema import TrainConfig, defaults, validate


def test_schema_defaults_equal_the_documented_yaml():
    """recipes/configs/sgda_cirl.yaml documents every key: it must hold exactly the schema's defaults."""
    documented = yaml.safe_load((CONFIG_DIR / "sgda_cirl.yaml").read_text())
    assert documented == defaults()
    assert load_config("sgda_cirl").to_dict() == defaults()


def test_every_shipped_config_is_valid():
    names = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
    training = [n for n in names if yaml.safe_load((CONFIG_DIR / f"{n}.yaml").read_text()).get("base")
                or n == "sgda_cirl"]
    assert {"sgda_cirl", "gda_cirl", "q_cirl", "q_cirl_implicit", "q_cirl_table_b1", "q_cirl_state_only"} <= set(training)
    for n in training:
        cfg = load_config(n)
        assert validate(cfg.to_dict()) == cfg.to_dict(), n


@pytest.mark.parametrize("override, key", [
    ("optim.eta_qq=1", "optim.eta_qq"), ("nope=1", "nope"), ("collector.bach_size=3", "collector.bach_size"),
])
def test_unknown_key_is_named_with_its_near_miss(override, key):
    with pytest.raises(ConfigError, match=f"unknown config key '{key}'"):
        load_config("sgda_cirl", [override])


@pytest.mark.parametrize("override, key, what", [
    ("runs=ten", "runs", "expects a number"),
    ("runs=0", "runs", ">= 1"),
    ("runs=2.5", "runs", "integer"),
    ("max_iter=1.5", "max_iter", "integer"),
    ("max_iter=-3", "max_iter", ">= 0"),
    ("optim.eta_q=inf", "optim.eta_q", "finite"),
    ("optim.eta_q=.nan", "optim.eta_q", "finite"),
    ("optim.eta_w=-1", "optim.eta_w", ">= 0"),
    ("beta=0", "beta", "> 0"),
    ("average=1", "average", "< 1"),
    ("collector.explore_eps=1.5", "collector.explore_eps", "<= 1"),
    ("hooks.tensorboard=3", "hooks.tensorboard", "true/false"),
    ("projection.kind=l3_ball", "projection.kind", "unknown value"),
    ("loss.q_kwargs=3", "loss.q_kwargs", "mapping"),
    ("world=", "world", "null is not allowed"),
    ("optim=3", "optim", "section"),
])
def test_wrong_types_and_ranges_name_the_key(override, key, what):
    with pytest.raises(ConfigError, match=f"'{key}'.*{what}|{what}.*'{key}'") as e:
        load_config("sgda_cirl", [override])
    assert "np.float64" not in str(e.value)


def test_scientific_notation_and_integers_given_as_floats():
    cfg = load_config("sgda_cirl", ["max_iter=2e5", "optim.eta_w=1e-3", "runs=4.0"])
    assert cfg.max_iter == 200000 and isinstance(cfg.max_iter, int) and cfg.runs == 4 and cfg.optim.eta_w == 1e-3


def test_a_variant_mapping_replaces_its_base_and_one_option_adds(tmp_path):
    base = load_config("q_cirl_implicit")
    assert base.loss.q_kwargs["alpha"] == 0.5
    assert load_config("q_cirl_implicit", ["loss.q_kwargs.alpha=2"]).loss.q_kwargs == {**base.loss.q_kwargs, "alpha": 2}
    assert load_config("q_cirl_state_only").loss.q_kwargs == {}


def test_duplicate_yaml_keys_and_empty_config_are_refused(tmp_path):
    f = tmp_path / "dup.yaml"
    f.write_text("base: sgda_cirl\nruns: 2\nruns: 3\n")
    with pytest.raises(ConfigError, match="given twice"):
        load_config("sgda_cirl", [f"config={f}"])
    with pytest.raises(ConfigError, match="config= is empty"):
        load_config("sgda_cirl", ["config="])


def test_the_schema_is_one_dataclass_tree_with_no_torch():
    import subprocess
    import sys

    code = "import sys, cirl_rl.core.schema, cirl_rl.core.config; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
    assert math.isclose(TrainConfig().optim.eta_q, defaults()["optim"]["eta_q"])


def test_an_unknown_learner_names_the_key_and_the_closest_name():
    """The config loads any name (the registry is open); the recipes' checks ask the registry."""
    from cirl_rl.app.registry import learner_of

    cfg = load_config("sgda_cirl", ["algorithm=sgdaa"])
    with pytest.raises(ConfigError, match=r"'algorithm'.*did you mean 'sgda'.*plugins"):
        learner_of(cfg)
