"""Sweeps (#14): per-run hyperparameters along R, the sweep's plan, its outputs, Ray Tune trials and resume.

The runs of one config share the collector's generator and the demonstrations' draw, so run ``r`` of a batch
is compared with run ``r`` of the same ``runs`` given a scalar (its random stream is the same whatever the other
runs' values): equal bit for bit.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from cirl_rl.app.experiment import make_expert, sample_demonstrations, summarise
from cirl_rl.app.registry import make_trainer
from cirl_rl.app.sweep import parse_args, plan, ray_available, run_sweep, settings
from cirl_rl.core.config import ConfigError, load_config
from cirl_rl.core.schema import PER_RUN_KEYS

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "recipes"))

QUIET = ["hooks.tensorboard=false", "hooks.progress=false", "hooks.checkpoint_every=0", "output.figures=false"]
SHORT = ["max_iter=120", "hooks.eval_every=40", "expert.cloned_transitions=20000"]
#: per-run key -> (its default, another value)
VALUES = {"optim.eta_q": (0.6, 0.2), "optim.eta_pi": (0.5, 0.2), "optim.eta_w": (0.3, 1.0), "optim.eta_xi": (1.0, 0.3),
          "optim.schedule_t0": (1000, 50), "beta": (0.1, 0.3), "projection.radius": (2.0, 0.5),
          "collector.explore_eps": (0.3, 0.8)}


@pytest.fixture(scope="module")
def setup4(tiny_cmdp):
    expert = make_expert(tiny_cmdp, beta=0.1)
    demos = sample_demonstrations(tiny_cmdp, expert.pi, 300, horizon=60, seed=0, runs=4)
    return tiny_cmdp, expert, demos


def _run(setup, overrides, tmp_path, name="sgda_cirl"):
    cmdp, expert, demos = setup
    cfg = load_config(name, ["runs=4", "world=tiny"] + QUIET + SHORT + overrides)
    return make_trainer(cfg, cmdp, expert, demos, tmp_path).run()


@pytest.fixture(scope="module")
def default4(setup4, tmp_path_factory):
    """The scalar defaults (every key's first value in VALUES), run once for the module."""
    return _run(setup4, [], tmp_path_factory.mktemp("default"))


def _state(tr, runs=slice(None)):
    return [x[runs] for x in (tr.critic.policy_q(), tr.policy.log_probs, tr.reward.w, tr.constraint.xi,
                              tr.output_policy(), tr.output_w())]


def _equal(a, b):
    return all(torch.equal(x, y) for x, y in zip(a, b))


def test_every_per_run_key_is_covered():
    assert set(VALUES) == set(PER_RUN_KEYS)
    assert all(load_config("sgda_cirl", [])[k.split(".")[0]][k.split(".")[1]] == v[0] if "." in k
               else load_config("sgda_cirl", [])[k] == v[0] for k, v in VALUES.items())  # the first is the default


@pytest.mark.parametrize("key", sorted(VALUES))
def test_a_list_gives_each_run_its_own_value(setup4, default4, tmp_path, key):
    a, b = VALUES[key]
    both = _run(setup4, [f"{key}=[{a},{b}]"], tmp_path)             # runs 0-1 take a, runs 2-3 take b
    only_a = default4                                                # a is the default
    only_b = _run(setup4, [f"{key}={b}"], tmp_path)
    assert _equal(_state(both, slice(0, 2)), _state(only_a, slice(0, 2)))
    assert _equal(_state(both, slice(2, 4)), _state(only_b, slice(2, 4)))
    assert not _equal(_state(both), _state(only_a))                  # the second value did something
    s = summarise(both)
    assert s["settings_per_run"] == {key: [float(a)] * 2 + [float(b)] * 2}
    sa = summarise(only_a)
    assert "settings_per_run" not in sa                              # scalars: the summary as before
    assert s["occupancy_l1_exact_expert"]["per_run"][:2] == sa["occupancy_l1_exact_expert"]["per_run"][:2]


def test_lists_of_equal_values_give_the_scalars_bits(setup4, default4, tmp_path):
    scalar = default4
    lists = _run(setup4, [f"{k}=[{v[0]},{v[0]},{v[0]},{v[0]}]" for k, v in VALUES.items()], tmp_path)
    assert _equal(_state(scalar), _state(lists))
    a, b = summarise(scalar), summarise(lists)
    for k in ("occupancy_l1_exact_expert", "reward_distance", "constraint_violation", "best_response_occupancy_l1"):
        assert a[k]["per_run"] == b[k]["per_run"], k


def test_per_run_lists_are_checked():
    with pytest.raises(ConfigError, match=r"'optim.eta_w' has 3 values for runs=4"):
        load_config("sgda_cirl", ["runs=4", "optim.eta_w=[0.1,0.2,0.3]"])
    with pytest.raises(ConfigError, match=r"'optim.eta_q\[1\]' must be > 0"):
        load_config("sgda_cirl", ["runs=4", "optim.eta_q=[0.1,0]"])
    with pytest.raises(ConfigError, match="expects a number"):
        load_config("sgda_cirl", ["runs=4", "max_iter=[1,2]"])       # not a per-run key
    cfg = load_config("sgda_cirl", ["runs=6", "optim.eta_w=[0.1,0.2,0.3]"])
    from cirl_rl.core.schema import per_run_values

    assert per_run_values(cfg.optim.eta_w, 6).tolist() == [0.1, 0.1, 0.2, 0.2, 0.3, 0.3]


@pytest.mark.parametrize("key", ["beta", "optim.eta_q"])
def test_q_cirl_refuses_the_lists_it_cannot_hold(key):
    from cirl_rl.app.registry import check_config

    cfg = load_config("q_cirl_implicit", ["runs=2", f"{key}=[0.1,0.2]"])
    with pytest.raises(ConfigError, match=f"'{key}'.*not supported with loss.q=iq_learn"):
        check_config(cfg)


def test_the_grid_expands_along_r_and_into_trials():
    spec = parse_args(["base=sgda_cirl", "grid.optim.eta_w=[0.1,0.3,1]", "grid.optim.eta_pi=[0.2,0.5]", "seeds=5"])
    pts = settings(spec)
    assert len(pts) == 6 and pts[0] == {"optim.eta_w": 0.1, "optim.eta_pi": 0.2} and pts[-1]["optim.eta_w"] == 1
    trials, along, outer = plan(spec)
    assert len(trials) == 1 and along == ["optim.eta_w", "optim.eta_pi"] and outer == []
    t = trials[0]
    assert "runs=30" in t.overrides and [s["optim.eta_w"] for s in t.along] == [0.1, 0.1, 0.3, 0.3, 1, 1]
    cfg = load_config("sgda_cirl", t.overrides)
    assert cfg.optim.eta_pi == [0.2, 0.5] * 3 and t.runs_of(2, 5) == slice(10, 15)
    # a key that changes the shapes (collector layout) is a trial of its own; the step sizes still ride along R
    spec = parse_args(["grid.collector.batch_size=[10,20]", "grid.optim.eta_w=[0.1,1]", "seeds=3"])
    trials, along, outer = plan(spec)
    assert outer == ["collector.batch_size"] and along == ["optim.eta_w"]
    assert [t.fixed for t in trials] == [{"collector.batch_size": 10}, {"collector.batch_size": 20}]
    assert all("runs=6" in t.overrides for t in trials)
    # along_r=false: every setting is its own trial
    assert len(plan(parse_args(["grid.optim.eta_w=[0.1,1]", "along_r=false"]))[0]) == 2


def test_random_search_is_log_uniform_for_step_sizes_and_reproducible():
    argv = ["random.optim.eta_w=[0.01,1]", "random.collector.explore_eps=[0.1,0.5]", "samples=400", "seeds=1"]
    pts = settings(parse_args(argv))
    w = np.array([p["optim.eta_w"] for p in pts])
    e = np.array([p["collector.explore_eps"] for p in pts])
    assert len(pts) == 400 and w.min() >= 0.01 and w.max() <= 1 and e.min() >= 0.1 and e.max() <= 0.5
    assert 0.35 < np.mean(w < 0.1) < 0.65                            # log-uniform: half the mass below 0.1
    assert 0.35 < np.mean(e < 0.3) < 0.65                            # uniform
    assert settings(parse_args(argv)) == pts
    with pytest.raises(ConfigError, match="unknown config key 'optim.eta_ww'"):
        parse_args(["grid.optim.eta_ww=[1,2]"])


def test_the_sweep_refuses_trials_without_ray_and_says_how_to_install(monkeypatch, tmp_path):
    import cirl_rl.app.sweep as sw

    monkeypatch.setattr(sw, "ray_available", lambda: False)
    spec = parse_args(["grid.collector.batch_size=[10,20]", f"out={tmp_path / 's'}"])
    with pytest.raises(ConfigError, match=r'pip install -e "\.\[sweep\]"'):
        run_sweep(spec)


@pytest.fixture(scope="module")
def tiny_file(tmp_path_factory, tiny_world):
    p = tmp_path_factory.mktemp("world") / "tiny.json"
    p.write_text(json.dumps(tiny_world.to_dict()))
    return p


def _common(tiny_file):
    return [f"world={tiny_file}", "max_iter=120", "hooks.eval_every=40", "expert.n_trajectories=200",
            "expert.horizon=40", "expert.cloned_transitions=20000"] + QUIET


def test_sweep_writes_its_outputs_and_best_yaml_reproduces_its_row(tiny_file, tmp_path):
    from sgda_cirl import main as train

    out = tmp_path / "sweep"
    res = run_sweep(parse_args(_common(tiny_file) + ["grid.optim.eta_w=[0.1,1]", "grid.optim.eta_pi=[0.2,0.5]",
                                                     "seeds=2", f"out={out}"]))
    for f in ("results.csv", "results.md", "sweep.png", "heatmap.png", "best.yaml", "sweep.json"):
        assert (out / f).is_file(), f
    rows = res["rows"]
    assert len(rows) == 4 and rows[0]["occupancy_l1_exact_expert"] <= rows[-1]["occupancy_l1_exact_expert"]
    # each row is its runs of the trial's summary
    s = json.loads((out / "trials" / "t000" / "summary.json").read_text())
    r = next(x for x in rows if x["optim.eta_w"] == 1 and x["optim.eta_pi"] == 0.5)
    assert r["runs"] == "6-7"
    assert r["reward_distance"] == pytest.approx(np.mean(s["reward_distance"]["per_run"][6:8]), rel=1e-12)
    assert s["settings_per_run"]["optim.eta_w"] == [0.1] * 4 + [1.0] * 4
    # best.yaml: the best setting as scalars, runs = seeds; run by the training recipe it gives its row
    best = yaml.safe_load((out / "best.yaml").read_text())
    assert best["runs"] == 2 and best["optim"]["eta_w"] == rows[0]["optim.eta_w"]
    assert best["optim"]["eta_pi"] == rows[0]["optim.eta_pi"]
    again = train([f"config={out / 'best.yaml'}", f"output.dir={tmp_path / 'again'}"])
    confirmed = res["confirmed"]
    for k in ("occupancy_l1_exact_expert", "reward_distance", "constraint_violation"):
        assert again[k]["per_run"] == confirmed[k]["per_run"], k
    assert "best.yaml run on its own" in (out / "results.md").read_text()
    # a trial's config.yaml run alone gives the trial's summary (same seeds)
    alone = train([f"config={out / 'trials' / 't000' / 'config.yaml'}", f"output.dir={tmp_path / 'alone'}"])
    assert alone["occupancy_l1_exact_expert"]["per_run"] == s["occupancy_l1_exact_expert"]["per_run"]


def test_an_interrupted_sweep_resumes_without_redoing_finished_trials(tiny_file, tmp_path, monkeypatch):
    out = tmp_path / "sweep"
    argv = _common(tiny_file) + ["grid.collector.batch_size=[6,8]", "seeds=1", "engine=serial", "confirm=false",
                                 f"out={out}"]
    monkeypatch.setenv("CIRL_SWEEP_FAIL_AFTER", "t000")            # stops right after the first trial
    with pytest.raises(RuntimeError, match="simulated interruption"):
        run_sweep(parse_args(argv))
    first = out / "trials" / "t000" / "summary.json"
    stamp = first.stat().st_mtime_ns
    assert not (out / "trials" / "t001" / "summary.json").exists()
    monkeypatch.delenv("CIRL_SWEEP_FAIL_AFTER")
    with pytest.raises(ConfigError, match="already holds a sweep"):
        run_sweep(parse_args(argv))
    res = run_sweep(parse_args([f"resume={out}"]))
    assert first.stat().st_mtime_ns == stamp                         # not run again
    assert (out / "trials" / "t001" / "summary.json").exists() and len(res["rows"]) == 2


needs_ray = pytest.mark.skipif(not ray_available(), reason='Ray Tune is optional: pip install -e ".[sweep]"')


@pytest.fixture
def ray_local():
    import ray

    ray.init(num_cpus=2, object_store_memory=int(2e8), include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.mark.slow
@needs_ray
def test_a_two_trial_ray_tune_sweep_runs_locally_and_resumes(tiny_file, tmp_path, monkeypatch, ray_local):
    out = tmp_path / "sweep"
    argv = _common(tiny_file) + ["grid.collector.batch_size=[6,8]", "grid.optim.eta_w=[0.1,1]", "seeds=1",
                                 "engine=ray", "ray.num_cpus=2", "confirm=false", "report_every=40", f"out={out}"]
    monkeypatch.setenv("CIRL_SWEEP_FAIL_AFTER", "t001")            # the second trial errs after its summary
    with pytest.raises(RuntimeError, match="trial\\(s\\) failed"):
        run_sweep(parse_args(argv))
    assert (out / "ray").is_dir()
    stamps = {t: (out / "trials" / t / "summary.json").stat().st_mtime_ns for t in ("t000", "t001")}
    monkeypatch.delenv("CIRL_SWEEP_FAIL_AFTER")
    res = run_sweep(parse_args([f"resume={out}"]))                 # Tuner.restore: the errored trial again
    assert len(res["trials"]) == 2 and len(res["rows"]) == 4
    for t, st in stamps.items():
        assert (out / "trials" / t / "summary.json").stat().st_mtime_ns == st, t   # neither trial trained again
    # each trial's summary equals its config run alone (same seeds)
    from sgda_cirl import main as train

    s = json.loads((out / "trials" / "t000" / "summary.json").read_text())
    alone = train([f"config={out / 'trials' / 't000' / 'config.yaml'}", f"output.dir={tmp_path / 'alone'}"])
    assert alone["occupancy_l1_exact_expert"]["per_run"] == s["occupancy_l1_exact_expert"]["per_run"]
