"""Slow tier: the issue's quality targets on the 6x6 world with the default configs (CIRL_RUN_SLOW=1).

The default tier checks that the algorithms learn on a tiny world; these check the real targets
at the real scale, as bench/bench_quality.py reports them, with a margin for seed noise.
"""

import numpy as np
import pytest

from cirl_rl.config import load_config
from cirl_rl.experiment import prepare
from cirl_rl.trainer import CIRLTrainer

pytestmark = pytest.mark.slow
QUIET = ["hooks.tensorboard=false", "hooks.progress=false", "hooks.checkpoint_every=0"]


def _run(name, overrides, tmp_path):
    cfg = load_config(name, QUIET + overrides)
    cmdp, expert, demos, _ = prepare(cfg)
    return CIRLTrainer(cfg, cmdp, expert, demos, tmp_path).run()


def test_sgda_default_converges_within_20k(tmp_path):
    """Measured at 20k: occupancy L1 0.013, reward distance 0.10 (seeds 0 and 1)."""
    from cirl_rl.experiment import _best_response_l1

    tr = _run("sgda_cirl", ["max_iter=20000", "hooks.eval_every=1000"], tmp_path)
    l1 = np.asarray(tr.history["occupancy_l1"][-1])
    assert l1.mean() <= 0.05, l1
    assert np.asarray(tr.history["constraint_violation"][-1]).max() <= 1e-3
    assert np.asarray(tr.history["reward_distance"][-1]).mean() <= 0.40
    # the expert is (nearly) soft-optimal for the learned r_w - Psi xi: the critic is not stale
    assert _best_response_l1(tr).mean() <= 0.05


def test_sgda_without_exploring_trajectories_has_a_stale_critic(tmp_path):
    """The same run with collector.explore_batch=0: the soft-optimal policy of its learned reward is
    far from the expert (the stale critic, docs/equations.md). With the previous default steps
    (eta_w 0.04, eta_pi 0.05) its policy still matched mu_E (L1 0.04) while that best response sat
    at 0.17; with the default steps the loop fails outright (L1 0.57, best response 0.78 at 20k)."""
    from cirl_rl.experiment import _best_response_l1

    tr = _run("sgda_cirl", ["max_iter=20000", "hooks.eval_every=1000", "collector.explore_batch=0"], tmp_path)
    br = _best_response_l1(tr)
    print("occupancy L1", np.asarray(tr.history["occupancy_l1"][-1]).mean(), "best response L1", br.mean())
    assert br.mean() >= 0.10, br


def test_gda_default_l2(tmp_path):
    tr = _run("gda_cirl", ["max_iter=20000", "hooks.eval_every=1000"], tmp_path)
    l1 = np.asarray(tr.history["occupancy_l1"][-1])
    assert l1.mean() <= 0.05, l1
    assert np.asarray(tr.history["constraint_violation"][-1]).max() <= 1e-3


def test_gda_l1_cloned_target_recovers_the_reward(tmp_path):
    """The cloned dual target (expert.target: cloned) with the L1 ball: reward distance <= 0.40
    (measured 0.28 at 20k; eq. (2.9) as the target gives 0.65 converged)."""
    tr = _run("gda_cirl", ["config=gda_cirl_l1", "max_iter=20000", "hooks.eval_every=1000"], tmp_path)
    assert np.asarray(tr.history["reward_distance"][-1]).mean() <= 0.40
    assert np.asarray(tr.history["occupancy_l1"][-1]).mean() <= 0.05
