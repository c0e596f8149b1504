"""The typed config schema: defaults once (equal to the documented YAML), unknown keys and wrong types
rejected with the key named, numbers finite and in range, every shipped config valid."""

import math
import re

import pytest
import yaml

from cirl_rl.core.config import CONFIG_DIR, ConfigError, load_config
from cirl_rl.core.schema import TrainConfig, defaults, validate


def documented_defaults() -> dict:
    """The commented-out reference in recipes/configs/sgda_cirl.yaml, uncommented and read."""
    lines = [re.sub(r"^# ( *[a-z_0-9]+:.*)$", r"\1", line) for line in (CONFIG_DIR / "sgda_cirl.yaml").read_text().splitlines()]
    return yaml.safe_load("\n".join(lines))


def test_schema_defaults_equal_the_documented_yaml():
    """recipes/configs/sgda_cirl.yaml documents every key, commented out: the list is exactly the schema's defaults,
    and the file itself sets nothing but its name (every default is written once, in the schema)."""
    assert documented_defaults() == defaults()
    assert yaml.safe_load((CONFIG_DIR / "sgda_cirl.yaml").read_text()) == {"config_name": "sgda_cirl"}
    assert load_config("sgda_cirl").to_dict() == defaults()


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v and not k.endswith("kwargs"):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_a_shipped_config_restates_no_value_of_its_base():
    """Each training config states only what it changes: no key equal to what its base (or the default) gives."""
    for f in sorted(CONFIG_DIR.glob("*.yaml")):
        data = yaml.safe_load(f.read_text()) or {}
        if f.stem == "sgda_cirl" or (not data.get("base") and "algorithm" not in data):
            continue                                          # the reference; the tools' configs (other schemas)
        ref = _flat(load_config(data["base"]).to_dict() if data.get("base") else defaults())
        same = [k for k, v in _flat({k: v for k, v in data.items() if k not in ("base", "config_name")}).items()
                if k in ref and ref[k] == v]
        assert same == [], f"{f.name} restates {same}"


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


def test_classes_the_config_builds_take_their_defaults_from_the_schema():
    """The hooks and the continuous env's parameters: a default written a second time (the checkpoint hook's
    10 000 against the schema's 50 000, the env's 400 steps against 300) fails here."""
    import inspect

    from cirl_rl.continuous.unicycle import UnicycleParams
    from cirl_rl.core import hooks
    from cirl_rl.core.schema import default

    pairs = [(hooks.CheckpointHook, "every", "hooks.checkpoint_every"), (hooks.TensorBoardHook, "every", "hooks.log_every"),
             (hooks.ProgressBarHook, "every", "hooks.log_every"), (hooks.EarlyStopHook, "metric", "hooks.early_stop_metric"),
             (hooks.EarlyStopHook, "patience", "hooks.early_stop_patience"), (hooks.EarlyStopHook, "tol", "hooks.early_stop_tol"),
             (hooks.ConvergenceHook, "every", "hooks.converge_every"), (hooks.ConvergenceHook, "window", "hooks.converge_window"),
             (hooks.ConvergenceHook, "tol", "hooks.converge_tol"), (hooks.ConvergenceHook, "min_iter", "hooks.converge_min_iter")]
    for cls, arg, key in pairs:
        assert inspect.signature(cls).parameters[arg].default == default(key), (cls.__name__, arg)
    p = UnicycleParams()
    for name in ("dt", "omega_max", "noise_rel", "noise_abs", "max_steps", "start_jitter", "action_repeat"):
        assert getattr(p, name) == default(f"env.{name}"), name
