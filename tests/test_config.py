import pytest

from cirl_rl.core.config import ConfigError, load_config


def test_defaults_and_overrides():
    cfg = load_config("sgda_cirl", ["runs=3", "optim.eta_q=0.25", "world=envs/lab_maze.json"])
    assert cfg.runs == 3 and cfg.optim.eta_q == 0.25 and cfg.world == "envs/lab_maze.json"
    assert cfg.collector.batch_size == 20 and cfg.collector.frames_per_batch == 10  # Table B.1 sampling
    assert load_config("sgda_cirl_table_b1").collector.max_steps == 10  # Table B.1: each trajectory from s0


def test_named_variants():
    b1 = load_config("sgda_cirl", ["config=sgda_cirl_table_b1"])
    assert (b1.beta, b1.optim.eta_q, b1.optim.eta_w, b1.optim.eta_xi, b1.optim.eta_pi) == (0.01, 0.05, 1e-3, 1e-2, 5e-4)
    assert b1.projection.kind == "l2_ball"
    gda = load_config("gda_cirl")
    assert gda.algorithm == "gda" and gda.loss.q == "exact"


def test_unknown_key_is_named():
    with pytest.raises(ConfigError, match=r"unknown config key 'optim.eta_qq'.*did you mean 'optim.eta_q'"):
        load_config("sgda_cirl", ["optim.eta_qq=1"])
    with pytest.raises(ConfigError, match="unknown config key 'nope'"):
        load_config("sgda_cirl", ["nope=1"])


def test_bad_values_and_syntax():
    with pytest.raises(ConfigError, match="'runs' expects a number"):
        load_config("sgda_cirl", ["runs=ten"])
    with pytest.raises(ConfigError, match="expected key=value"):
        load_config("sgda_cirl", ["runs"])
    with pytest.raises(ConfigError, match="named configs are"):
        load_config("sgda_cirl", ["config=does_not_exist"])


def test_scientific_notation_is_a_number(tmp_path):
    # YAML 1.1 reads 1e-3 (no dot) as a string; the override and a config file both mean the number
    cfg = load_config("sgda_cirl", ["optim.eta_w=1e-3", "max_iter=2e5"])
    assert cfg.optim.eta_w == 0.001 and cfg.max_iter == 200000 and isinstance(cfg.max_iter, int)
    f = tmp_path / "mine.yaml"
    f.write_text("base: sgda_cirl\nconfig_name: mine\noptim:\n  eta_q: 5e-2\n")
    assert load_config(str(f)).optim.eta_q == 0.05
    with pytest.raises(ConfigError, match="'runs' expects a number"):
        load_config("sgda_cirl", ["runs=1.5e"])


def test_a_config_file_without_base_is_checked_against_the_recipe_default(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("optim:\n  eta_qq: 0.1\n")
    with pytest.raises(ConfigError, match=r"unknown config key 'optim.eta_qq'.*did you mean 'optim.eta_q'"):
        load_config("sgda_cirl", [f"config={f}"])
    f.write_text("optim:\n  eta_q: 0.1\n")
    cfg = load_config("sgda_cirl", [f"config={f}"])
    assert cfg.optim.eta_q == 0.1 and cfg.optim.eta_w == load_config("sgda_cirl").optim.eta_w  # the rest: defaults
    with pytest.raises(ConfigError, match="already"):
        load_config("sgda_cirl", ["config=sgda_cirl_l2", "config=sgda_cirl_lab"])


def test_recipes_report_bad_input_without_a_traceback(capsys):
    from cirl_rl.app.experiment import run_cli

    with pytest.raises(SystemExit) as e:
        run_cli(lambda argv: load_config("sgda_cirl", argv), ["optim.eta_qq=1"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "optim.eta_qq" in err and "Traceback" not in err
