"""The learning checks, one function each, shared by the tests (seed 0) and ``bench/bench_seeds.py`` (seeds 0-9).

Each check trains a small problem with a known answer for a given ``seed`` (the learner's seed and its data's)
and returns its :class:`Margin` rows: the value measured, the threshold and which side passes. The tests assert
every row (:func:`assert_margins`); the bench prints the pass rate and the smallest margin of each row over
the seeds, at 1 and 2 torch threads. A threshold lives here once, so the tests and the bench cannot drift.

Margins are relative: ``(threshold - value) / |threshold|`` for an upper bound, ``(value - threshold) /
|threshold|`` for a lower one (absolute where the threshold is 0); a row passes when its margin is ``>= 0``.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
QUIET = ["hooks.tensorboard=false", "hooks.progress=false", "hooks.checkpoint_every=0", "hooks.converge=false"]


def threads() -> str:
    """The caller's torch thread count as a config override: the trainer sets ``cfg.threads`` when it starts, and a
    check run at 2 threads (``bench/bench_seeds.py``, ``CIRL_TEST_THREADS=2``) must train at 2."""
    return f"threads={torch.get_num_threads()}"


@dataclass(frozen=True)
class Margin:
    """One assertion of a learning check: ``value <= threshold`` (``upper``) or ``value >= threshold``."""

    name: str
    value: float
    threshold: float
    upper: bool = True

    @property
    def margin(self) -> float:
        d = self.threshold - self.value if self.upper else self.value - self.threshold
        return d / abs(self.threshold) if self.threshold else d           # absolute against a threshold of 0

    @property
    def ok(self) -> bool:
        return bool(self.margin >= 0)

    def __str__(self) -> str:
        op = "<=" if self.upper else ">="
        return f"{self.name}: {self.value:.4g} {op} {self.threshold:.4g} (margin {self.margin_text})"

    @property
    def margin_text(self) -> str:
        return f"{self.margin:+.1%}" if self.threshold else f"{self.margin:+.4g}"


def below(name: str, values, threshold: float) -> Margin:
    """Every run's value ``<= threshold``: the row holds the worst run."""
    return Margin(name, float(np.max(np.asarray(values, dtype=float))), float(threshold), True)


def above(name: str, values, threshold: float) -> Margin:
    """Every run's value ``>= threshold``: the row holds the worst run."""
    return Margin(name, float(np.min(np.asarray(values, dtype=float))), float(threshold), False)


def assert_margins(rows: list[Margin]) -> None:
    bad = [str(r) for r in rows if not r.ok]
    assert not bad, "; ".join(bad) + "\nall: " + "; ".join(map(str, rows))


# ------------------------------------------------------------------------------------------ tabular (tiny world)
TINY_GRID = {
    # 4 x 3 grid, exit in the top-right corner, one constrained cell in the middle of the straight path
    "gamma": 0.8, "noise": 0.05, "gridsize": 1, "dimensions": [3, 2], "offset": [1.5, 1.0],
    "actions": [[0, -1], [1, 0], [0, 1], [-1, 0]], "b_values": {"default": 0.02}, "b_units": "occupancy",
    "exits": [[[3, 2], [3, 2]]],
    "obstacles": {"c": [[[1, 1], [2, 1]]]},
}

_SETUPS: dict[int, tuple] = {}


def tiny_setup(seed: int = 0):
    """The tiny world :data:`TINY_GRID` (also ``tests/conftest.py``'s ``TINY``) with its exact expert (beta 0.1) and 3000 demonstrations per run for
    2 runs, sampled with ``seed`` (cached per seed)."""
    if seed not in _SETUPS:
        from cirl_rl.app.experiment import make_expert, sample_demonstrations
        from cirl_rl.model.cmdp import TabularCMDP
        from cirl_rl.model.world import world_from_dict

        cmdp = TabularCMDP.from_world(world_from_dict(TINY_GRID, source="tests/conftest.py:TINY"))
        expert = make_expert(cmdp, beta=0.1)
        _SETUPS[seed] = (cmdp, expert, sample_demonstrations(cmdp, expert.pi, 3000, horizon=60, seed=seed, runs=2))
    return _SETUPS[seed]


def merged(*groups) -> list[str]:
    """``key=value`` lists joined, a later group's key replacing an earlier one's (the command line refuses a key
    given twice; a check's own settings override the shared defaults)."""
    out: dict[str, str] = {}
    for g in groups:
        for a in g:
            out[a.split("=", 1)[0]] = a
    return list(out.values())


def tabular_trainer(setup, name: str, overrides: list[str], out, seed: int = 0):
    from cirl_rl.app.registry import make_trainer
    from cirl_rl.core.config import load_config

    cmdp, expert, demos = setup
    cfg = load_config(name, merged(["runs=2", "world=tiny", f"seed={seed}", threads()], QUIET, overrides))
    return make_trainer(cfg, cmdp, expert, demos, out)


def _constraint_and_reward(tr) -> list[Margin]:
    """The expert's multiplier is 0.246 (the constraint binds): xi must be learned, not left at 0; the reward close
    to r_E (the zero reward is at distance ~1 on this world)."""
    xi = tr.constraint.xi.detach().flatten().numpy()
    return [above("xi", xi, 0.1), below("xi", xi, 1.0),
            below("reward_distance", tr.history["reward_distance"][-1], 0.45)]


def _exit_is_the_rewarding_state(tr) -> Margin:
    """The known answer: ``w`` is largest at the exit. Row value: the exit's weight minus the largest other one."""
    exit_s = int(torch.nonzero(tr.cmdp.terminal)[0])
    w = tr.reward.w.detach().double()
    others = torch.cat([w[:, :exit_s], w[:, exit_s + 1:]], -1).max(-1).values
    gap = (w[:, exit_s] - others).numpy()
    return Margin("w[exit] - max other w", float(gap.min()), 0.0, False)


def gda_tiny(seed: int = 0) -> list[Margin]:
    """GDA-CIRL (Algorithm 1), 3000 iterations on the tiny world."""
    with tempfile.TemporaryDirectory() as d:
        tr = tabular_trainer(tiny_setup(seed), "gda_cirl", ["max_iter=3000", "hooks.eval_every=500"], d, seed).run()
    return [below("occupancy_l1", tr.history["occupancy_l1"][-1], 0.06),
            below("constraint_violation", tr.history["constraint_violation"][-1], 2e-3),
            _exit_is_the_rewarding_state(tr), *_constraint_and_reward(tr)]


def sgda_tiny(seed: int = 0) -> list[Margin]:
    """SGDA-CIRL (Algorithm 2), 6000 iterations on the tiny world, from far away (L1 > 0.5 at the start)."""
    with tempfile.TemporaryDirectory() as d:
        tr = tabular_trainer(tiny_setup(seed), "sgda_cirl", ["max_iter=6000", "hooks.eval_every=1000"], d, seed).run()
    return [below("occupancy_l1", tr.history["occupancy_l1"][-1], 0.12),
            above("occupancy_l1 at the start", tr.history["occupancy_l1"][0], 0.5),
            _exit_is_the_rewarding_state(tr), *_constraint_and_reward(tr)]


def q_cirl_tiny(seed: int = 0) -> list[Margin]:
    """Q-CIRL (Algorithm 3), 1500 iterations: the expert's occupancy (uniform is at L1 ~1), its constraint kept, xi
    learned, and the recovered reward makes the expert optimal (best response close to the expert)."""
    from cirl_rl.model import metrics

    setup = tiny_setup(seed)
    cmdp, expert, _ = setup
    with tempfile.TemporaryDirectory() as d:
        tr = tabular_trainer(setup, "q_cirl_implicit", ["max_iter=1500", "hooks.eval_every=500"], d, seed).run()
    xi = tr.constraint.xi.detach().flatten().numpy()
    br = metrics.best_response_l1(cmdp.P, cmdp.nu0, tr.lagrangian_reward(), expert.mu, cmdp.gamma, tr.beta)
    return [below("occupancy_l1", tr.history["occupancy_l1"][-1], 0.06),
            below("constraint_violation", tr.history["constraint_violation"][-1], 2e-3),
            above("xi", xi, 0.05), below("xi", xi, 1.0), below("best_response_l1", br.numpy(), 0.08)]


IQ_VARIANTS = {"plain": {}, "value-mixture": {"second_term": "value", "mixture": True}, "absorbing-zero":
               {"absorbing": "zero"}}


def iq_learn_imitates(seed: int = 0, variant: str = "plain") -> list[Margin]:
    """IQ-Learn alone: ``pi = softmax(Q_r / beta)`` re-read every step; 300 SGD steps with the closed-form gradient
    bring the policy's exact occupancy within 0.06 (L1) of the expert's (the uniform start is ~0.7 away)."""
    from tensordict import TensorDict

    from cirl_rl.model import exact
    from cirl_rl.model.estimation import first_episode_mask
    from cirl_rl.model.modules import TabularSoftQ
    from cirl_rl.tabular.collectors import TabularCollector
    from cirl_rl.tabular.objectives import IQLearnLoss

    cmdp = tiny_setup(0)[0]
    S, A, g, beta = cmdp.n_states, cmdp.n_actions, cmdp.gamma, 0.1
    expert = exact.soft_value_iteration(cmdp.P, cmdp.r, g, beta)
    mu_E = exact.occupancy(cmdp.P, cmdp.nu0, expert.pi, g)
    demos = next(iter(TabularCollector(cmdp, expert.pi.unsqueeze(0), [1, 300], frames_per_batch=30, max_steps=30,
                                       seed=2 * seed)))
    demos.set("mask", first_episode_mask(demos))
    q = TabularSoftQ(1, S, A, dtype=torch.float64)
    pi = torch.full((1, S, A), 1.0 / A, dtype=torch.float64)
    loss = IQLearnLoss(q, lambda: pi.log(), beta, terminal=cmdp.terminal, **IQ_VARIANTS[variant])
    loss.make_value_estimator(gamma=g)
    col = iter(TabularCollector(cmdp, pi, [1, 20], frames_per_batch=10, max_steps=100, seed=2 * seed + 1))
    start = float((exact.occupancy(cmdp.P, cmdp.nu0, pi[0], g) - mu_E).abs().sum())
    for _ in range(300):
        td = {"expert": demos}
        if loss.needs_policy_batch:
            td["policy"] = next(col)  # the collector re-reads pi (updated in place)
        loss.grad_(TensorDict(td, batch_size=[1]))
        with torch.no_grad():
            q.Q -= 4.0 * q.Q.grad
            pi.copy_(torch.softmax(q.Q / beta, -1))
    l1 = float((exact.occupancy(cmdp.P, cmdp.nu0, pi[0], g) - mu_E).abs().sum())
    return [above("occupancy_l1 at the start", [start], 0.5), below("occupancy_l1", [l1], 0.06)]


# ------------------------------------------------------------------------------------------ SAC-CIRL (tiny room)
TINY_ROOM = {"description": "3x3 open room of 0.25 m cells, one exit in a corner", "gamma": 0.9, "gridsize": 0.25,
             "dimensions": [0.5, 0.5], "offset": [0.25, 0.25], "noise": 0.0,
             "actions": [[0, -1], [1, 0], [0, 1], [-1, 0]], "exit_reward": 1.0, "b_values": {"default": 1.0},
             "exits": [[[0.5, 0.5], [0.5, 0.5]]], "obstacles": {"1": [[[0.0, 0.5], [0.0, 0.5]]]}}

SAC_ARGS = ["runs=2", "sac.hidden=64", "sac.batch_size=128", "sac.init_random_frames=200", "env.num_envs=4",
            "env.max_steps=60", "env.eval_episodes=16", "expert.n_trajectories=32", "projection.radius=1.0",
            "optim.eta_w=0.05", "optim.eta_xi=0.1", "sac.alpha=0.5", "hooks.tensorboard=false", "hooks.progress=false",
            "env.room_walls=slide", "sac.normalise=false", "sac.fourier=0", "sac.cell_embedding=false"]
# sac.fourier=0 sac.cell_embedding=false: the plain MLP on the raw position (the basis needs sac.normalise); the room
# has 9 cells, so neither the basis nor the cell rows are needed, and the thresholds below were set without them.
# sac.normalise=false: the room is 0.75 m across, so the raw positions already span less than the unit box; mapping
# them to [-1, 1] (the default, which the 6x6 and lab runs need: docs/results.md) scales them up 2.7x, and the
# thresholds below were set on the raw inputs (with the box, runs dipped to 2 in 8 successes in one of the last
# five evaluations at seeds 0 and 1). tests/test_sac_loss.py checks the box itself.
# env.room_walls=slide: the room is 0.75 m across and its exit sits in a corner, while the supervisor's look-ahead
# (env.room_walls: stop, the default) reaches 0.2 m ahead at top speed: most headings near a wall would end the
# episode, a different problem from the one this check has a known answer for (the tests of the stop rule are in
# tests/test_unicycle.py; the 6x6 and lab-maze runs in docs/results.md use it).
# sac.alpha: the temperature of the maximum-entropy game. At the default's 0.05 the soft best response is nearly
# deterministic and the slower, stochastic tracking expert sits at the kink of the dual between "drive to the exit"
# and "stay away": the reward's exit weight swung by O(1) and every run alternated between all and 1 of 8 episodes
# (docs/results.md, "The tiny room's oscillation"). At 0.5 the dual is smooth and the runs settle.
SAC_ITERATIONS, SAC_EVAL_EVERY = 2500, 250


def sac_trainer(world: Path, out: Path, *extra: str, seed: int = 0):
    from cirl_rl.app.continuous_experiment import prepare_continuous
    from cirl_rl.app.registry import make_trainer
    from cirl_rl.core.config import load_config

    cfg = load_config("sac_cirl", merged([f"world={world}", *SAC_ARGS, f"output.dir={out}", f"seed={seed}",
                                          f"expert.seed={1000 + seed}", threads()], extra))
    cmdp, expert, demos, info = prepare_continuous(cfg)
    return make_trainer(cfg, cmdp, expert, demos, out), info


def train_sac_tiny(seed: int, out: Path) -> tuple:
    """2500 iterations of SAC-CIRL on the tiny room, evaluated every 250 (the learning check and the checkpoint
    tests share one such run)."""
    world = Path(out) / "tiny_open.json"
    world.write_text(json.dumps(TINY_ROOM))
    tr, info = sac_trainer(world, Path(out) / "run", f"max_iter={SAC_ITERATIONS}", f"hooks.eval_every={SAC_EVAL_EVERY}",
                           "hooks.checkpoint_every=0", seed=seed)
    tr.run()
    return tr, info, Path(out) / "run", world


def sac_margins(tr, info) -> list[Margin]:
    """The actor reaches the exit from the learned reward alone, and stays there: every run succeeds in every one
    of the last five evaluations (16 episodes each) at >= 90 % of the expert's rate, with >= half the expert's
    true return; the mean success grew by >= 0.4 over training; the learned reward is closer to ``r_E`` than at
    the start."""
    h = tr.history
    sr = np.stack(h["success_rate"])                                  # [evaluations, R]
    expert_sr = float(info["expert"]["success_rate"])
    ret = np.asarray(h["discounted_return"][-1])
    rd = np.asarray(h["reward_distance"])
    assert expert_sr == 1.0, f"the problem's premise: the tracking expert reaches the exit every time ({expert_sr})"
    return [above("success_rate, every run, last 5 evaluations", sr[-5:].min(0), 0.9 * expert_sr),
            Margin("mean success_rate, last - first evaluation", float(sr[-1].mean() - sr[0].mean()), 0.4, False),
            above("discounted_return / expert's", ret / float(info["expert"]["discounted_return"]), 0.5),
            below("reward_distance, last / first", rd[-1] / rd[0], 1.0)]


def sac_tiny(seed: int = 0) -> list[Margin]:
    with tempfile.TemporaryDirectory() as d:
        tr, info, _, _ = train_sac_tiny(seed, Path(d))
        return sac_margins(tr, info)


#: every default-tier learning check, by name: ``name -> check(seed)``
CHECKS: dict[str, Callable[[int], list[Margin]]] = {
    "gda_tiny": gda_tiny,
    "sgda_tiny": sgda_tiny,
    "q_cirl_tiny": q_cirl_tiny,
    **{f"iq_learn_{v}": (lambda seed, v=v: iq_learn_imitates(seed, v)) for v in IQ_VARIANTS},
    "sac_tiny": sac_tiny,
}


# ------------------------------------------------------------------------------------------ slow tier (6x6 world)
def _run6(name: str, overrides: list[str], seed: int):
    from cirl_rl.app.experiment import prepare
    from cirl_rl.app.registry import make_trainer
    from cirl_rl.core.config import load_config

    cfg = load_config(name, merged(QUIET, [f"seed={seed}", f"expert.seed={1000 + seed}", threads()], overrides))
    cmdp, expert, demos, _ = prepare(cfg)
    with tempfile.TemporaryDirectory() as d:
        return make_trainer(cfg, cmdp, expert, demos, d).run()


def sgda_default_20k(seed: int = 0) -> list[Margin]:
    """The SGDA-CIRL default at 20k iterations (measured: occupancy L1 0.013, reward distance 0.10): the mean over
    runs within the thresholds, and the expert (nearly) soft-optimal for the learned ``r_w - Psi xi``."""
    from cirl_rl.app.summary import _best_response_l1

    tr = _run6("sgda_cirl", ["max_iter=20000", "hooks.eval_every=1000"], seed)
    h = tr.history
    return [below("mean occupancy_l1", [np.mean(h["occupancy_l1"][-1])], 0.05),
            below("constraint_violation", h["constraint_violation"][-1], 1e-3),
            below("mean reward_distance", [np.mean(h["reward_distance"][-1])], 0.40),
            below("mean best_response_l1", [float(_best_response_l1(tr).mean())], 0.05)]


def sgda_stale_critic_20k(seed: int = 0) -> list[Margin]:
    """The same run with ``collector.explore_batch=0``: the soft-optimal policy of its learned reward is far from
    the expert (the stale critic, ``docs/equations.md``)."""
    from cirl_rl.app.summary import _best_response_l1

    tr = _run6("sgda_cirl", ["max_iter=20000", "hooks.eval_every=1000", "collector.explore_batch=0"], seed)
    return [above("mean best_response_l1", [float(_best_response_l1(tr).mean())], 0.10)]


def gda_default_20k(seed: int = 0) -> list[Margin]:
    """GDA-CIRL's default (L2 ball) at 20k iterations."""
    h = _run6("gda_cirl", ["max_iter=20000", "hooks.eval_every=1000"], seed).history
    return [below("mean occupancy_l1", [np.mean(h["occupancy_l1"][-1])], 0.05),
            below("constraint_violation", h["constraint_violation"][-1], 1e-3)]


def gda_l1_cloned_20k(seed: int = 0) -> list[Margin]:
    """The cloned dual target with the L1 ball recovers the reward (measured 0.28 at 20k)."""
    h = _run6("gda_cirl", ["config=gda_cirl_l1", "max_iter=20000", "hooks.eval_every=1000"], seed).history
    return [below("mean reward_distance", [np.mean(h["reward_distance"][-1])], 0.40),
            below("mean occupancy_l1", [np.mean(h["occupancy_l1"][-1])], 0.05)]


def q_cirl_default_20k(seed: int = 0) -> list[Margin]:
    """The Q-CIRL default (a reward head on the state features without the constrained cells, its target calibrated
    to the budget) learns its constraint as a constraint: ``xi`` near the expert's 0.972 in every run (measured over
    seeds 0-9, 100 runs: 0.87-1.18 of it, median error 3.9 %; without the calibration 0.55-1.28, and the thesis's free
    ``Q_r``, ``config=q_cirl_implicit``, ends at 0-0.33) and a reward at EPIC <= 0.022 (the free ``Q_r``: 0.48)."""
    tr = _run6("q_cirl", ["max_iter=20000", "hooks.eval_every=1000"], seed)
    h, xi = tr.history, tr.constraint.xi.detach().flatten().numpy()
    xi_E = float(tr.expert.xi.flatten()[0])
    return [above("xi / expert's", xi / xi_E, 0.7), below("xi / expert's", xi / xi_E, 1.3),
            below("|median xi / expert's - 1|", [abs(float(np.median(xi)) / xi_E - 1)], 0.1),
            below("mean epic", [np.mean(h["epic"][-1])], 0.05),
            below("mean occupancy_l1", [np.mean(h["occupancy_l1"][-1])], 0.03),
            below("constraint_violation", h["constraint_violation"][-1], 1e-3)]


def ppo_transfer(seed: int = 0) -> list[Margin]:
    """PPO (``recipes/sb3_retrain.py``) on a noisy copy of the true state reward in the moved-obstacles world: >= 90 %
    of the target expert's true return with the constraint cost within b + 10 % (about 2 min)."""
    import sys

    sys.path.insert(0, str(ROOT / "recipes"))
    import sb3_retrain
    from test_sb3_retrain import _fake_checkpoint, _reward

    from cirl_rl.model.world import load_world

    world = load_world(ROOT / "envs" / "gridworld_6x6.json")
    r = torch.as_tensor(np.stack([np.repeat(_reward(world, seed)[:, None], 4, 1)]))
    with tempfile.TemporaryDirectory() as d:
        ck = _fake_checkpoint(Path(d) / "checkpoint.pt", world, r)
        s = sb3_retrain.main([f"reward={ck}", "progress=false", f"output.dir={d}/out", f"seed={seed}", threads()])
    a = s["agent"]["policy"]
    return [above("true_return / target expert's", [a["fraction_of_expert_return"]], 0.9),
            below("cost / b", a["cost_over_b"], 1.1)]


#: the slow tier's learning checks (``CIRL_RUN_SLOW=1``), by name
SLOW_CHECKS: dict[str, Callable[[int], list[Margin]]] = {
    "sgda_default_20k": sgda_default_20k,
    "sgda_stale_critic_20k": sgda_stale_critic_20k,
    "gda_default_20k": gda_default_20k,
    "gda_l1_cloned_20k": gda_l1_cloned_20k,
    "q_cirl_default_20k": q_cirl_default_20k,
    "ppo_transfer": ppo_transfer,
}
