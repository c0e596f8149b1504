"""The trainer end to end: it learns on a tiny world with a known answer, checkpoints, resumes
bit-identically, and swaps pieces from the config."""

import numpy as np
import pytest
import torch
from learning_checks import assert_margins, gda_tiny, merged, sgda_tiny
from tensordict import TensorDict
from torchrl.objectives import LossModule

from cirl_rl.app.experiment import sample_demonstrations
from cirl_rl.app.registry import make_trainer
from cirl_rl.core.config import ConfigError, load_config
from cirl_rl.core.io import torch_load
from cirl_rl.model import exact
from cirl_rl.model.checkpoint import load_policy

QUIET = ["hooks.tensorboard=false", "hooks.progress=false", "hooks.checkpoint_every=0", "hooks.converge=false"]


def _trainer(setup, name, overrides, tmp_path):
    cmdp, expert, demos = setup
    cfg = load_config(name, merged(["runs=2", "world=tiny"], QUIET, overrides))
    return make_trainer(cfg, cmdp, expert, demos, tmp_path)


def _l1(tr):
    return tr.history["occupancy_l1"][-1]


def test_gda_learns_tiny_world():
    """GDA-CIRL's learning check (``learning_checks.gda_tiny``; seeds 0-9 in ``bench/bench_seeds.py``)."""
    assert_margins(gda_tiny(0))


def test_sgda_learns_tiny_world():
    """SGDA-CIRL's learning check (``learning_checks.sgda_tiny``; seeds 0-9 in ``bench/bench_seeds.py``)."""
    assert_margins(sgda_tiny(0))


PID = ["dual.reward=pid", "dual.reward_kwargs.kp=0.5", "dual.constraint=pid", "dual.constraint_kwargs.kp=2"]


@pytest.mark.parametrize("kind,dual", [("tabular", []), ("torchrl", []), ("tabular", PID)],
                         ids=["tabular", "torchrl", "pid-dual-steps"])
def test_checkpoint_round_trip_and_bit_identical_resume(tiny_setup, tmp_path, kind, dual):
    n = 400 if kind == "tabular" else 60
    ov = [f"max_iter={n}", f"hooks.eval_every={n // 4}", f"collector.kind={kind}", *dual]
    full = _trainer(tiny_setup, "sgda_cirl", ov, tmp_path / "a").run()
    _trainer(tiny_setup, "sgda_cirl", [f"max_iter={n // 2}", f"hooks.eval_every={n // 4}", f"collector.kind={kind}",
                                       *dual], tmp_path / "b").run()
    if dual:  # a PID step's integral is its own state, apart from w and xi: the checkpoint carries it
        steps = full.parts.constraint_step, full.parts.reward_step
        assert all(type(st).__name__.startswith("PID") for st in steps)
        assert not torch.equal(full.parts.constraint_step.integral, full.constraint.xi)
    torch.manual_seed(12345)  # the resumed process starts from another global RNG state
    ck = torch_load(tmp_path / "b" / "checkpoint.pt")
    assert ck["format"].startswith("cirl_rl.checkpoint") and ck["state"]["iteration"] == n // 2
    assert ck["config"]["max_iter"] == n // 2 and ck["world"] is not None
    for k in ("Q", "policy_log_probs", "w", "xi", "reward"):
        assert ck["state"][k].shape[0] == 2
    resumed = _trainer(tiny_setup, "sgda_cirl", ov, tmp_path / "c")
    resumed.load_state_dict(ck["state"])
    resumed.run()
    fa, ra = full.parts.averager.avg, resumed.parts.averager.avg
    for a, b in ((full.critic.qvalue.Q, resumed.critic.qvalue.Q), (full.policy.log_probs, resumed.policy.log_probs),
                 (full.reward.w, resumed.reward.w), (full.constraint.xi, resumed.constraint.xi),
                 (fa["policy"], ra["policy"]), (fa["w"], ra["w"])):
        assert torch.equal(a.detach(), b.detach())
    assert full.history["iteration"] == resumed.history["iteration"]
    for k in ("occupancy_l1", "reward_distance"):
        np.testing.assert_array_equal(np.stack(full.history[k]), np.stack(resumed.history[k]))


def test_policy_from_checkpoint_rolls_out(tiny_setup, tmp_path):
    from cirl_rl.model.cmdp import TabularCMDP

    tr = _trainer(tiny_setup, "gda_cirl", ["max_iter=1500", "hooks.eval_every=500"], tmp_path).run()
    lp = load_policy(tmp_path / "checkpoint.pt", run=1)
    torch.testing.assert_close(lp.probs, tr.output_policy()[1].double())
    env_cmdp = TabularCMDP.from_world(lp.world)  # the world the checkpoint carries, not the fixture's CMDP
    assert env_cmdp.fingerprint() == tiny_setup[0].fingerprint()

    def mean_length(pi):  # steps to the exit over 400 sampled episodes
        td = sample_demonstrations(env_cmdp, pi, 400, horizon=60, seed=3)
        return float(td.get("mask").sum()) / 400

    learned, expert = mean_length(lp.probs), mean_length(tiny_setup[1].pi)
    uniform = mean_length(torch.full_like(lp.probs, 0.25))
    assert abs(learned - expert) < 0.3 * abs(uniform - expert), (learned, expert, uniform)  # it acts like the expert
    with pytest.raises(ValueError, match="run=5 out of range"):
        load_policy(tmp_path / "checkpoint.pt", run=5)


def test_checkpoint_write_is_atomic(tiny_setup, tmp_path, monkeypatch):
    """A write that fails half-way leaves the previous checkpoint whole and no temporary file behind."""
    tr = _trainer(tiny_setup, "sgda_cirl", ["max_iter=20", "hooks.eval_every=10"], tmp_path).run()
    path = tmp_path / "checkpoint.pt"
    before = path.read_bytes()
    real_save = torch.save

    def failing_save(obj, f, *a, **k):
        real_save({"partial": torch.zeros(1000)}, f)  # some bytes reach the file, then the disk fills up
        raise OSError("No space left on device")

    monkeypatch.setattr(torch, "save", failing_save)
    tr.max_iter = 40
    with pytest.raises(OSError, match="No space"):
        tr.run()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_file()) == ["checkpoint.pt"]
    monkeypatch.undo()
    assert torch_load(path)["state"]["iteration"] == 20


def test_early_stop_tolerance_stops_a_flat_run(tiny_setup, tmp_path):
    # band 0 would never hold for noisy SGDA; an absolute tolerance on the occupancy L1 does
    tr = _trainer(tiny_setup, "gda_cirl", ["max_iter=20000", "hooks.eval_every=100", "hooks.early_stop=true",
                                           "hooks.early_stop_patience=5", "hooks.early_stop_tol=1e-3",
                                           "hooks.early_stop_metric=occupancy_l1"], tmp_path)
    from cirl_rl.core.hooks import EarlyStopHook

    next(h for h in tr.hooks if isinstance(h, EarlyStopHook)).band = 0.0  # only the tolerance can stop it
    tr.run()
    assert tr.iteration < 20000 and tr.stop_reason.startswith("early stop")
    win = np.stack(tr.history["occupancy_l1"][-5:])
    assert (win.max(0) - win.min(0) <= 1e-3).all()


def test_load_checkpoint_gives_back_everything(tiny_setup, tmp_path):
    from cirl_rl.model.checkpoint import load_checkpoint

    tr = _trainer(tiny_setup, "sgda_cirl", ["max_iter=200", "hooks.eval_every=100"], tmp_path).run()
    ck = load_checkpoint(tmp_path / "checkpoint.pt")
    assert ck.iteration == 200 and ck.runs == 2 and ck.config.to_dict() == tr.cfg.to_dict()
    assert ck.world.fingerprint() == tr.cmdp.fingerprint()
    torch.testing.assert_close(ck.reward, tr.output_reward())
    torch.testing.assert_close(ck.policy, tr.output_policy())
    torch.testing.assert_close(ck.w, tr.output_w())  # the reported (averaged) w
    for a, b in ((ck.Q, tr.critic.qvalue.Q), (ck.xi, tr.constraint.xi)):
        assert torch.equal(a, b.detach())
    assert ck.history["iteration"].tolist() == tr.history["iteration"]
    torch.testing.assert_close(ck.policy_of(1).probs, tr.output_policy()[1].double())
    with pytest.raises(ValueError, match="out of range"):
        ck.policy_of(2)
    bad = tmp_path / "x.pt"
    torch.save({"format": "something else"}, bad)
    with pytest.raises(ValueError, match="not a cirl-rl training checkpoint"):
        load_checkpoint(bad)


def test_swaps_from_config(tiny_setup, tmp_path):
    from cirl_rl.tabular.objectives import ExactSoftQEvaluation, SoftQLoss
    tr = _trainer(tiny_setup, "sgda_cirl", ["max_iter=50", "loss.q=exact"], tmp_path)
    assert isinstance(tr.critic.evaluation, ExactSoftQEvaluation)
    tr = _trainer(tiny_setup, "gda_cirl", ["max_iter=50", "loss.q=soft_td"], tmp_path)
    assert isinstance(tr.critic.loss, SoftQLoss)
    tr = _trainer(tiny_setup, "gda_cirl", ["max_iter=200", "projection.kind=l1_ball", "projection.radius=0.5",
                                           "optim.eta_w=1.0"], tmp_path).run()
    assert (tr.reward.w.detach().abs().sum(-1) <= 0.5 + 1e-9).all()
    tr = _trainer(tiny_setup, "gda_cirl", ["max_iter=100", "dual.constraint=none"], tmp_path).run()
    assert (tr.constraint.xi.detach() == 0).all()
    with pytest.raises(ConfigError, match="loss.q"):
        _trainer(tiny_setup, "sgda_cirl", ["loss.q=nope"], tmp_path)
    with pytest.raises(ValueError, match="projection"):
        _trainer(tiny_setup, "sgda_cirl", ["projection.kind=l3_ball"], tmp_path)


class _PlainTDLoss(LossModule):
    """A user's Q loss as docs/extending.md describes it: forward only (autograd), no grad_, no
    normalise option, no set_terminal. Plain TD(0) on the soft target, exits bootstrapped as states."""

    def __init__(self, qvalue, log_policy, reward, beta):
        super().__init__()
        self.qvalue, self._log_policy, self._reward, self.beta, self.calls = qvalue, log_policy, reward, beta, 0

    def make_value_estimator(self, value_type=None, gamma=0.9, **kw):
        self.gamma = gamma
        return self

    def forward(self, td):
        self.calls += 1
        Q = self.qvalue.Q
        R = Q.shape[0]
        s, a = td["observation"].reshape(R, -1), td["action"].reshape(R, -1)
        s2 = td["next", "observation"].reshape(R, -1)
        lp = self._log_policy().detach()
        V = (lp.exp() * (Q.detach() - self.beta * lp)).sum(-1)
        r = self._reward().detach().to(Q.dtype)
        y = r.flatten(1).gather(1, s * Q.shape[2] + a) + self.gamma * V.gather(1, s2)
        q = Q.flatten(1).gather(1, s * Q.shape[2] + a)
        return TensorDict({"loss_qvalue": 0.5 * ((q - y) ** 2).mean(-1).sum()}, [])


def test_a_registered_q_loss_runs_from_the_config(tiny_setup, tmp_path, monkeypatch):
    from cirl_rl.tabular import objectives

    monkeypatch.setitem(objectives.Q_STEPS, "plain_td", _PlainTDLoss)
    tr = _trainer(tiny_setup, "sgda_cirl", ["max_iter=30", "loss.q=plain_td", "hooks.eval_every=10", "hooks.log_every=10",
                                            "hooks.tensorboard=true"], tmp_path)
    assert isinstance(tr.critic.loss, _PlainTDLoss) and tr.policy.explore_envs > 0  # a TD critic: exploring envs
    q0 = tr.critic.qvalue.Q.detach().clone()
    tr.run()
    assert tr.critic.loss.calls >= 30  # the trainer stepped it (forward + backward + SGD), and TensorBoard logged it
    assert not torch.equal(tr.critic.qvalue.Q.detach(), q0)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ev = EventAccumulator(str(next((tmp_path / "tensorboard").glob("events.*")))).Reload()
    assert "losses/loss_qvalue" in ev.Tags()["scalars"]


def test_policy_step_swaps_from_the_config(tiny_setup, tmp_path):
    beta = 0.1
    for name in ("soft_policy_iteration", "npg"):
        tr = _trainer(tiny_setup, "gda_cirl", ["max_iter=3", f"loss.policy={name}", "optim.eta_pi=0.01",
                                               "optim.eta_w=1"], tmp_path)
        for _ in range(3):  # after the first dual step the reward, and so Q, is no longer flat
            tr.step()
        Q = tr.critic.qvalue.Q.detach()  # the exact Q^pi the last policy step read (the duals do not touch Q)
        assert (Q.max(-1).values - Q.min(-1).values).max() > 0.1
        spi = torch.log_softmax(Q / beta, -1)
        same = torch.allclose(tr.policy.log_probs.detach(), spi, atol=1e-6)
        assert same == (name == "soft_policy_iteration"), name  # eq. (2.10) with eta = (1-gamma)/beta only
    with pytest.raises(ConfigError, match="soft_policy_iteration"):
        _trainer(tiny_setup, "sgda_cirl", ["loss.policy=soft_policy_iteration", "optim.decay=[eta_pi]"], tmp_path)


@pytest.mark.parametrize("override, key", [
    ("dtype=float16", "dtype"),
    ("hooks.eval_every=0", "hooks.eval_every"),
    ("hooks.log_every=0", "hooks.log_every"),
    ("hooks.early_stop=true", None),  # fine on its own
    ("hooks.early_stop_metric=foo", "hooks.early_stop_metric"),
    ("collector.batch_size=0", "collector.batch_size"),
    ("optim.eta_q=-1", "optim.eta_q"),
    ("optim.eta_w=-0.1", "optim.eta_w"),
    ("beta=0", "beta"),
    ("loss.q_normalise=nope", "q_normalise"),
    ("loss.policy=nope", "loss.policy"),
    ("optim.eta_pi=5", "optim.eta_pi"),
    ("reward.features=nope", "reward.features"),
    ("projection.kind=l3_ball", "projection.kind"),
    ("projection.radius=-1", "projection.radius"),
])
def test_bad_config_values_are_config_errors_naming_the_key(tiny_setup, tmp_path, override, key):
    extra = ["hooks.early_stop=true"] if "early_stop_metric" in override else []
    if key is None:
        _trainer(tiny_setup, "sgda_cirl", [override], tmp_path)
        return
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        _trainer(tiny_setup, "sgda_cirl", [override] + extra, tmp_path)


def test_iterate_averaging_is_reported_and_saved(tiny_setup, tmp_path):
    tr = _trainer(tiny_setup, "sgda_cirl", ["max_iter=300", "hooks.eval_every=100", "average=0.01"], tmp_path).run()
    avg, last = tr.output_policy(), tr.policy.probs()
    torch.testing.assert_close(avg.sum(-1), torch.ones(2, 12))
    assert not torch.allclose(avg, last)
    # the evaluation scores the averaged iterate
    mu = exact.occupancy(tr.cmdp.P, tr.cmdp.nu0, avg.double(), tr.cmdp.gamma)
    l1 = (mu - tr.expert.mu).abs().sum((-1, -2))
    torch.testing.assert_close(torch.as_tensor(tr.history["occupancy_l1"][-1]), l1)
    lp = load_policy(tmp_path / "checkpoint.pt", run=0)
    torch.testing.assert_close(lp.probs, avg[0].double())


@pytest.mark.parametrize("power", [0.0, 1.0, 2.0])
def test_average_power_weighs_iterates_polynomially(tiny_setup, tmp_path, power):
    """``average_power = k``: the reported policy is sum_t c_t pi_t / sum_t c_t with c_t = C(t + k, k)
    (~ t^k / k!: uniform for k = 0, linear for k = 1), the recursion x += (k+1)/(t+k+1) (x_t - x)."""
    from math import comb

    tr = _trainer(tiny_setup, "sgda_cirl", ["max_iter=40", "average=1e-9", f"average_power={power}",
                                            "hooks.eval_every=1000"], tmp_path)
    iterates = []
    for t in range(40):
        tr.step()
        tr.iteration = t + 1  # as run() counts
        iterates.append(tr.policy.probs().double().clone())
    c = torch.tensor([comb(t + int(power), int(power)) for t in range(40)], dtype=torch.float64)
    want = (torch.stack(iterates) * c[:, None, None, None]).sum(0) / c.sum()
    torch.testing.assert_close(tr.output_policy().double(), want, rtol=1e-5, atol=1e-6)
    if power:  # the weighting matters: the plain running mean differs
        assert not torch.allclose(tr.output_policy().double(), torch.stack(iterates).mean(0), atol=1e-4)


def test_averaging_rule_says_what_is_reported(tiny_setup, tmp_path):
    tr = _trainer(tiny_setup, "sgda_cirl", [], tmp_path)  # default: 0.0005 x inverse schedule < 1/(t+1)
    assert tr.averaging_rule().startswith("averaged policy and w: the running mean of all iterates")
    tr = _trainer(tiny_setup, "sgda_cirl", ["average=0.01", "optim.schedule=constant"], tmp_path)
    assert tr.averaging_rule().endswith("until iteration 100, then an EMA of rate 0.01")  # 1/(t+1) < 0.01 from 100
    assert _trainer(tiny_setup, "gda_cirl", [], tmp_path).averaging_rule() == "last iterate"


def test_average_power_rejects_negative(tiny_setup, tmp_path):
    with pytest.raises(ConfigError, match="average_power"):
        _trainer(tiny_setup, "sgda_cirl", ["average_power=-1"], tmp_path)


def test_pm5_convergence_rule():
    from cirl_rl.core.hooks import pm5_convergence

    steps = np.arange(0, 700, 100)
    vals = np.array([[1.0, 0.5], [0.5, 0.2], [0.2, 0.11], [0.104, 0.2], [0.1, 0.101], [0.1, 0.1], [0.1, 0.1]])
    # run 0 enters +-5 % of 0.1 at step 300 (0.104) and stays; run 1 leaves it at step 300 (0.2), so 400
    assert pm5_convergence(vals, steps).tolist() == [300, 400]


def test_early_stop_hook_stops_a_converged_run(tiny_setup, tmp_path):
    tr = _trainer(tiny_setup, "gda_cirl", ["max_iter=20000", "hooks.eval_every=100", "hooks.early_stop=true",
                                           "hooks.early_stop_patience=5"], tmp_path).run()
    assert tr.iteration < 20000 and tr.stop_reason.startswith("early stop")
    last = np.stack(tr.history["occupancy_l1"][-5:])
    assert (np.abs(last - last[-1]) <= 0.05 * last[-1]).all()


def test_early_stop_takes_any_recorded_metric_and_names_the_recorded_ones(tiny_setup, tmp_path):
    """EPIC stops a run like any metric the evaluation records; a metric this learner does not record (a continuous
    learner's success_rate on a tabular one) is refused naming the key and the metrics it does record."""
    tr = _trainer(tiny_setup, "gda_cirl", ["max_iter=20000", "hooks.eval_every=100", "hooks.early_stop=true",
                                           "hooks.early_stop_patience=5", "hooks.early_stop_metric=epic"],
                  tmp_path / "a").run()
    assert tr.iteration < 20000 and "epic" in tr.stop_reason
    with pytest.raises(ConfigError, match=r"hooks.early_stop_metric.*'success_rate'.*occupancy_l1"):
        _trainer(tiny_setup, "gda_cirl", ["max_iter=300", "hooks.eval_every=100", "hooks.early_stop=true",
                                          "hooks.early_stop_metric=success_rate"], tmp_path / "b").run()


def test_torchrl_collector_swaps_in_from_the_config(tiny_setup, tmp_path):
    from cirl_rl.tabular.collectors import TabularCollector

    tr = _trainer(tiny_setup, "sgda_cirl", ["max_iter=60", "hooks.eval_every=30", "collector.kind=torchrl"], tmp_path)
    assert not isinstance(tr.collector, TabularCollector)
    tr.run()
    assert tr.iteration == 60 and np.isfinite(tr.history["occupancy_l1"][-1]).all()
    assert not torch.allclose(tr.critic.qvalue.Q.detach(), torch.zeros_like(tr.critic.qvalue.Q))


def test_expert_demonstrations_sit_in_a_replay_buffer(tiny_setup, tmp_path):
    from torchrl.data import TensorDictReplayBuffer

    from cirl_rl.model.estimation import empirical_occupancy

    tr = _trainer(tiny_setup, "sgda_cirl", ["max_iter=1"], tmp_path)
    demos = tiny_setup[2]
    buf = tr.expert_data.buffer
    assert isinstance(buf, TensorDictReplayBuffer) and len(buf) == 2 * 3000
    torch.testing.assert_close(tr.expert_mu_hat, empirical_occupancy(demos, 12, 4, tiny_setup[0].gamma))
    # per-run batches [R, batch, T]: each run draws from its own demonstrations
    per_run = _trainer(tiny_setup, "sgda_cirl", ["max_iter=1", "expert.batch=7"], tmp_path).expert_data
    b = per_run.sample()
    assert b.batch_size == torch.Size([2, 7, 60])
    for r in range(2):
        rows = per_run.demos[r]["observation"]
        for i in range(7):
            assert (rows == b[r, i]["observation"]).all(-1).any()


def test_expert_target_from_the_config(tiny_setup, tmp_path):
    from cirl_rl.model.estimation import cloned_policy, empirical_occupancy

    cmdp, _, demos = tiny_setup
    S, A = cmdp.n_states, cmdp.n_actions
    gda = _trainer(tiny_setup, "gda_cirl", ["expert.target=cloned", "expert.calibrate=none"], tmp_path)
    want = exact.occupancy(cmdp.P, cmdp.nu0, cloned_policy(demos, S, A), cmdp.gamma)
    torch.testing.assert_close(gda.parts.expert_target_mu, want)
    emp = _trainer(tiny_setup, "gda_cirl", ["expert.target=empirical", "expert.calibrate=none"], tmp_path)
    torch.testing.assert_close(emp.parts.expert_target_mu, empirical_occupancy(demos, S, A, cmdp.gamma))
    # SGDA: simulated with the collector's truncation; near the exact cloned occupancy for long episodes
    sg = _trainer(tiny_setup, "sgda_cirl", ["expert.target=cloned", "expert.calibrate=none",
                                            "expert.cloned_transitions=100000", "collector.max_steps=60"], tmp_path)
    assert ((sg.parts.expert_target_mu - want).abs().sum((-1, -2)) < 0.06).all()
    with pytest.raises(ConfigError, match="expert.target"):
        _trainer(tiny_setup, "gda_cirl", ["expert.target=cloned_policy"], tmp_path)


def test_episodes_continue_across_iterations_when_max_steps_exceeds_a_batch(tiny_setup, tmp_path):
    tr = _trainer(tiny_setup, "sgda_cirl", ["collector.frames_per_batch=5", "collector.max_steps=40"], tmp_path)
    b1, b2 = tr.collector.next(), tr.collector.next()
    assert b1.batch_size[-1] == 5
    steps = torch.cat([b1["step_count"], b2["step_count"]], -2).squeeze(-1)
    assert int(steps.max()) >= 5  # some episode went on into the second batch


def test_streams_whose_batches_hold_no_episode_start_do_not_break_the_estimate(tiny_setup, tmp_path):
    """Two steps per batch, episodes of up to 60: most batches hold no start for a run; the
    occupancy is then the discounted visits over a running mean of the starts (renewal ratio)."""
    tr = _trainer(tiny_setup, "sgda_cirl", ["collector.batch_size=1", "collector.frames_per_batch=2",
                                            "collector.max_steps=60", "max_iter=300", "hooks.eval_every=100"],
                  tmp_path).run()
    starts = tr.parts.estimator.starts
    assert tr.iteration == 300 and starts is not None and (starts < 1).all()
    assert np.isfinite(np.asarray(tr.history["occupancy_l1"][-1])).all()


def test_exploring_trajectories_feed_the_q_step_only(tiny_setup, tmp_path):
    """collector.explore_batch adds exploring envs after the on-policy ones: the Q step sees the
    whole batch, the dual steps the occupancy of the on-policy envs alone."""
    from cirl_rl.model.estimation import empirical_occupancy

    tr = _trainer(tiny_setup, "sgda_cirl", ["collector.batch_size=6", "collector.explore_batch=3",
                                            "collector.explore_eps=0.5", "max_iter=1"], tmp_path)
    assert tr.policy.explore_eps == 0.5 and tr.policy.explore_envs == 3
    seen = {}
    q_grad, estimate = tr.critic.loss.grad_, tr.parts.estimator

    def spy_q(batch):
        seen["q"] = batch.batch_size
        return q_grad(batch)

    def spy_estimate(policy, batch):
        out = estimate(policy, batch)
        seen["mu"] = out.mu.clone()
        return out

    tr.critic.loss.grad_, tr.parts.estimator = spy_q, spy_estimate
    tr.step()
    T = tr.collector.frames_per_batch
    assert tuple(seen["q"]) == (2, 9, T) and tuple(tr.last_batch.batch_size) == (2, 9, T)
    on = tr.last_batch[:, :6]
    mu_sum, n0 = empirical_occupancy(on, 12, 4, tr.cmdp.gamma, normalise=False, step_bound=tr.cfg.collector.max_steps + 1)
    torch.testing.assert_close(seen["mu"].double(), (mu_sum / n0[:, None, None]).double(), rtol=1e-5, atol=1e-7)
    with pytest.raises(ConfigError, match="explore_eps"):
        _trainer(tiny_setup, "sgda_cirl", ["collector.explore_batch=2", "collector.explore_eps=0.0"], tmp_path)
    # GDA-CIRL (exact Q) has no critic to feed: no exploring envs
    assert _trainer(tiny_setup, "gda_cirl", ["max_iter=1"], tmp_path).policy.explore_envs == 0


def test_convergence_rule_stops_when_w_and_xi_settle(tiny_setup, tmp_path):
    """hooks.converge: every run's reported w and xi moved <= 1 % at each of the last 5 checks -> stop; the summary
    says where each run met the rule and why training stopped. The rule reads iterates only (no expert)."""
    from cirl_rl.app.experiment import summarise
    from cirl_rl.core.hooks import ConvergenceHook

    on = ["hooks.converge=true", "hooks.converge_every=250", "max_iter=30000", "hooks.eval_every=250"]
    tr = _trainer(tiny_setup, "sgda_cirl", on, tmp_path).run()
    hook = next(h for h in tr.hooks if isinstance(h, ConvergenceHook))
    assert tr.stop_reason.startswith("converged") and tr.iteration < 30000
    assert (hook.converged_at > 0).all() and hook.converged_at.max() == tr.iteration
    c = summarise(tr)["convergence"]
    assert c["stopped_at"] == tr.iteration and c["converged_at"] == hook.converged_at.tolist()
    # where it stopped, the learner is where a fixed 6000-iteration run gets (learning_checks.sgda_tiny)
    assert (tr.history["occupancy_l1"][-1] < 0.12).all()
    w = [r[1] for r in hook.records]
    assert all(((b - a).abs().sum(-1) <= 0.01 * b.abs().sum(-1)).all() for a, b in zip(w[:-1], w[1:]))
    # the converged run's checkpoint holds tensors and plain values only: transfer, export and resume read it
    from cirl_rl.model.checkpoint import load_checkpoint

    ck = tmp_path / "checkpoint.pt"
    assert ck.exists()
    torch.load(ck, weights_only=True)
    assert load_checkpoint(ck).runs == tr.R


def test_convergence_rule_changes_nothing_until_it_stops(tiny_setup, tmp_path):
    """The rule consumes no random numbers and writes nothing: with it on but unable to stop (min_iter past the end),
    a run is bit-identical to one with it off; its state survives a checkpoint."""
    from cirl_rl.core.hooks import ConvergenceHook

    base = ["max_iter=1500", "hooks.eval_every=500"]
    off = _trainer(tiny_setup, "sgda_cirl", base, tmp_path / "off").run()
    on = _trainer(tiny_setup, "sgda_cirl", base + ["hooks.converge=true", "hooks.converge_every=100",
                                                   "hooks.converge_min_iter=100000"], tmp_path / "on").run()
    assert torch.equal(off.reward.w, on.reward.w) and torch.equal(off.constraint.xi, on.constraint.xi)
    np.testing.assert_array_equal(np.stack(off.history["occupancy_l1"]), np.stack(on.history["occupancy_l1"]))
    hook = next(h for h in on.hooks if isinstance(h, ConvergenceHook))
    again = ConvergenceHook(every=100)
    again.load_state_dict(hook.state_dict())
    assert len(again.records) == 6 and torch.equal(again.records[-1][1], hook.records[-1][1])
    assert (again.converged_at == -1).all()                                          # min_iter: none stopped


def test_convergence_rule_waits_for_a_required_metric(tiny_setup, tmp_path):
    """hooks.converge_require: a run whose w and xi have settled converges only once its latest evaluation's metric
    is within the bound. A bound the metric never meets keeps every run going to the cap; a bound it always meets
    stops where the plain rule does; a metric the learner does not record is refused naming the key."""
    from cirl_rl.core.hooks import ConvergenceHook

    base = ["hooks.converge=true", "hooks.converge_every=250", "hooks.eval_every=250"]
    free = _trainer(tiny_setup, "sgda_cirl", base + ["max_iter=30000"], tmp_path / "a").run()
    assert free.stop_reason.startswith("converged") and free.iteration < 30000
    cap = f"max_iter={free.iteration + 1000}"
    held = _trainer(tiny_setup, "sgda_cirl", base + [cap, "hooks.converge_require=w_norm",
                                                     "hooks.converge_require_max=0.0"], tmp_path / "b").run()
    hook = next(h for h in held.hooks if isinstance(h, ConvergenceHook))
    assert held.iteration == free.iteration + 1000 and held.stop_reason == "max_iter reached"
    assert (hook.converged_at < 0).all()
    loose = _trainer(tiny_setup, "sgda_cirl", base + [cap, "hooks.converge_require=occupancy_l1",
                                                      "hooks.converge_require_max=10"], tmp_path / "c").run()
    assert loose.iteration == free.iteration and "occupancy_l1 <= 10" in loose.stop_reason
    with pytest.raises(ConfigError, match=r"hooks.converge_require.*'success_rate'"):
        _trainer(tiny_setup, "sgda_cirl", base + [cap, "hooks.converge_require=success_rate"], tmp_path / "d").run()
