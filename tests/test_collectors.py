"""TabularCollector: same layout as Collector over TabularEnv, same law, same carry-over semantics."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats
from test_envs import check_guide_layout, exit_tail
from torchrl.collectors import Collector

from cirl_rl.envs import TabularEnv
from cirl_rl.tabular.collectors import TabularCollector, alias_table
from cirl_rl.tabular.policy import TabularPolicy


def random_policy(R, S, A, seed=0, **kw):
    g = torch.Generator().manual_seed(seed)
    return TabularPolicy(torch.randn(*R, S, A, generator=g), **kw)


def layout(td):
    return {k: (tuple(v.shape), v.dtype) for k, v in td.items(True, True)}


def torchrl_batches(cmdp, pol, batch, T, n_batches, max_steps, positions=False, seed=0):
    env = TabularEnv(cmdp, batch_size=batch, max_steps=max_steps, positions=positions, seed=seed)
    col = Collector(env, pol, frames_per_batch=env.batch_size.numel() * T,
                    total_frames=n_batches * env.batch_size.numel() * T, auto_register_policy_transforms=False)
    return list(col)


# ----------------------------------------------------------------------------- layout
@pytest.mark.parametrize("case", ["runs", "shared", "positions+logprob", "lab"])
def test_same_layout_as_collector(case, cmdp6, lab_world):
    from cirl_rl.model.cmdp import TabularCMDP

    m = TabularCMDP.from_world(lab_world) if case == "lab" else cmdp6
    S, A = m.n_states, m.n_actions
    batch, R = {"shared": ([6], None), "lab": ([2, 3], 2)}.get(case, ([2, 3], 2))
    pol = (TabularPolicy.uniform(R, S, A, return_log_prob=case == "positions+logprob") if R
           else TabularPolicy.uniform(None, S, A))
    positions = case == "positions+logprob"
    ref = torchrl_batches(m, pol, batch, 5, 2, max_steps=4, positions=positions)
    tc = TabularCollector(m, pol, batch, frames_per_batch=5, total_frames=2 * 6 * 5, max_steps=4,
                          positions=positions, seed=0)
    ours = list(tc)
    assert len(ours) == len(ref) == len(tc) == 2
    for a, b in zip(ref, ours):
        assert layout(a) == layout(b)
        assert a.batch_size == b.batch_size == (*batch, 5)
        assert a.names == b.names and a["next"].names == b["next"].names
        assert all(v.is_contiguous() for v in b.values(True, True))
        check_guide_layout(b, (*batch, 5), m.n_constraints)
        # the root done keys are False in both: done envs were auto-reset before the next step
        for k in ("done", "terminated", "truncated"):
            assert not a[k].any() and not b[k].any()


def test_minimal_is_a_subset_of_the_same_samples(cmdp6):
    pol = random_policy([2], cmdp6.n_states, cmdp6.n_actions)
    full = TabularCollector(cmdp6, pol, [2, 50], frames_per_batch=7, max_steps=9, seed=5)
    mini = TabularCollector(cmdp6, pol, [2, 50], frames_per_batch=7, max_steps=9, seed=5, minimal=True)
    keys = ["observation", "action", "step_count", ("next", "observation"), ("next", "terminated"),
            ("next", "done"), ("next", "constraint_cost")]
    for _ in range(3):
        a, b = full.rollout(), mini.rollout()
        assert set(b.keys(True, True)) == set(keys)
        assert (a.select(*keys) == b).all()


# ----------------------------------------------------------------------------- law
def exact_state_law(cmdp, pi, steps, max_steps):
    """Exact law of (s_t, step_count_t) of one auto-reset env after ``steps`` steps, ``[R, S, max_steps]``."""
    P = cmdp.P.numpy()
    term = cmdp.terminal.numpy()
    nu0 = cmdp.nu0.numpy()
    Ppi = np.einsum("rsa,sat->rst", pi, P)                                         # [R, S, S']
    p = np.zeros((pi.shape[0], cmdp.n_states, max_steps))
    p[:, :, 0] = nu0
    for _ in range(steps):
        moved = np.einsum("rsn,rst->rtn", p, Ppi)                                   # mass at s' before reset
        reset = moved[:, term].sum((1, 2)) + moved[:, ~term, max_steps - 1].sum(1)
        q = np.zeros_like(p)
        q[:, ~term, 1:] = moved[:, ~term, :-1]
        q[:, :, 0] += reset[:, None] * nu0
        p = q
    return p


def chi2_pvalue(counts, expected):
    """Goodness of fit with cells of expected count < 5 pooled."""
    big = expected >= 5
    o = np.append(counts[big], counts[~big].sum())
    e = np.append(expected[big], expected[~big].sum())
    keep = e > 0
    stat = ((o[keep] - e[keep]) ** 2 / e[keep]).sum()
    return stats.chi2.sf(stat, keep.sum() - 1)


@pytest.mark.parametrize("cdf_layout", ["columns", "split"])
def test_state_law_matches_exact_and_collector(cmdp6, monkeypatch, cdf_layout):
    """(s, step_count) after 11 steps (3 batches of 4, auto-reset, truncation at 6) vs the exact chain,
    for Collector over TabularEnv and for TabularCollector (both cdf layouts); and the pooled state-visitation
    of the ~18k transitions per run of each agree within their (per-env, clustered) standard errors."""
    import cirl_rl.tabular.collectors as col

    monkeypatch.setattr(col, "_SPLIT_LAYOUT_BYTES", 0 if cdf_layout == "split" else 1 << 40)
    m, R, N, T, ms = cmdp6, 2, 1500, 4, 6
    S, A = m.n_states, m.n_actions
    pol = random_policy([R], S, A, seed=1)
    law = exact_state_law(m, pol.probs().double().numpy(), 3 * T - 1, ms)
    ref = torch.cat(torchrl_batches(m, pol, [R, N], T, 3, max_steps=ms, seed=2), -1)
    tc = TabularCollector(m, pol, [R, N], frames_per_batch=T, max_steps=ms, seed=3)
    assert tc._split == (cdf_layout == "split")
    ours = torch.cat([tc.rollout() for _ in range(3)], -1)
    for td in (ref, ours):
        s, n = td["observation"][..., -1], td["step_count"][..., -1, 0]
        for r in range(R):
            counts = np.zeros((S, ms))
            np.add.at(counts, (s[r].numpy(), n[r].numpy()), 1)
            assert chi2_pvalue(counts.ravel(), N * law[r].ravel()) > 1e-4
    # pooled visitation: per-env histograms, mean and clustered standard error per state
    hist = [torch.nn.functional.one_hot(td["observation"], S).double().mean(-2) for td in (ref, ours)]  # [R, N, S]
    diff = hist[0].mean(1) - hist[1].mean(1)
    se = (hist[0].var(1) / N + hist[1].var(1) / N).sqrt()
    z = diff[se > 0] / se[se > 0]
    assert z.abs().max() < 5, z.abs().max()
    assert (diff.abs().sum(-1) / 2 < 0.5 * 3 * se.sum(-1)).all(), "total variation beyond its tolerance"


def test_discounted_return_and_cost_match_exact(cmdp6):
    """First-episode discounted reward (with the exit tail) and cost average to the exact CMDP values."""
    from cirl_rl.model.exact import expected_costs, occupancy

    m = cmdp6
    pol = random_policy([], m.n_states, m.n_actions, seed=4)
    td = TabularCollector(m, pol, [4000], frames_per_batch=150, seed=0).rollout()
    done = td["next", "done"].squeeze(-1).long()
    first = (done.cumsum(-1) - done) == 0
    disc = m.gamma ** td["step_count"].squeeze(-1).double() * first
    G = (disc * td["next", "reward"].squeeze(-1)).sum(-1)
    Cst = (disc * td["next", "constraint_cost"][..., 0]).sum(-1)
    mu = occupancy(m.P, m.nu0, pol.probs().double(), m.gamma)
    for est, exact in ((G, (mu * m.r).sum() / (1 - m.gamma)), (Cst, expected_costs(mu, m.Psi, m.gamma)[0])):
        se = est.std() / len(est) ** 0.5
        assert abs(est.mean() - exact) < 5 * se + 1e-3, (est.mean().item(), exact.item(), se.item())


def test_alias_table_exact():
    p = np.array([0.5, 0.1, 0.3, 0.1])
    prob, alias = alias_table(p)
    n = len(p)
    # the law of the alias draw, column by column
    law = prob / n
    np.add.at(law, alias, (1 - prob) / n)
    np.testing.assert_allclose(law, p)


# ----------------------------------------------------------------------------- semantics across batches
def test_carry_over_semantics(cmdp6):
    m, (R, N, T, ms) = cmdp6, (3, 40, 6, 5)
    pol = random_policy([R], m.n_states, m.n_actions, seed=2, return_log_prob=True)
    tc = TabularCollector(m, pol, [R, N], frames_per_batch=T, max_steps=ms, seed=0, positions=True)
    td = torch.cat([tc.rollout() for _ in range(4)], -1)
    s, a, s2 = td["observation"], td["action"], td["next", "observation"]
    n, n2 = td["step_count"].squeeze(-1), td["next", "step_count"].squeeze(-1)
    term, trunc, done = (td["next", k].squeeze(-1) for k in ("terminated", "truncated", "done"))
    keep = ~done[..., :-1]
    assert torch.equal(s[..., 1:][keep], s2[..., :-1][keep])
    assert torch.equal(n[..., 1:], torch.where(done[..., :-1], 0, n[..., :-1] + 1))
    assert torch.equal(n2, n + 1) and torch.equal(trunc, n2 >= ms) and torch.equal(done, term | trunc)
    assert torch.equal(term, m.terminal[s2]) and not m.terminal[s].any()
    assert torch.equal(td["action_log_prob"], pol.log_probs[torch.arange(R)[:, None, None], s, a])
    r_exp = m.r[s, a] + torch.where(term, exit_tail(m)[s2], 0.0)
    torch.testing.assert_close(td["next", "reward"].squeeze(-1), r_exp.float())
    torch.testing.assert_close(td["next", "constraint_cost"], m.Psi[s, a].float())
    c2 = td["next", "constraint_cost"]
    prev = torch.cat([torch.zeros_like(c2[..., :1, :]), c2[..., :-1, :]], -2)
    torch.testing.assert_close(td["constraint_cost"], torch.where((n == 0).unsqueeze(-1), 0.0, prev))
    pos = torch.as_tensor(m.world.state_positions(), dtype=torch.float32)
    torch.testing.assert_close(td["position"], pos[s])
    # traj ids: Collector's rule, replayed on the done flags (new ids in time-major, env-minor order)
    ids = td["collector", "traj_ids"].reshape(R * N, -1)
    d = done.reshape(R * N, -1)
    cur, nxt = torch.arange(R * N), R * N
    for t in range(d.shape[1]):
        assert torch.equal(ids[:, t], cur)
        k = int(d[:, t].sum())
        cur = cur.masked_scatter(d[:, t], torch.arange(nxt, nxt + k))
        nxt += k


def test_traj_ids_and_counts_match_collector_rule_on_same_dones(cmdp6):
    """A deterministic policy on a noise-free chain gives Collector and TabularCollector the same dones."""
    from cirl_rl.model.cmdp import TabularCMDP
    from cirl_rl.model.world import world_from_dict

    w = world_from_dict({**cmdp6.world.to_dict(), "noise": 0.0, "nu0": [[0, 0]]})
    m = TabularCMDP.from_world(w)
    pol = TabularPolicy.from_probs(torch.nn.functional.one_hot(torch.full((2, m.n_states), 2), 4).float())
    ref = torchrl_batches(m, pol, [2, 3], 4, 4, max_steps=7)
    tc = TabularCollector(m, pol, [2, 3], frames_per_batch=4, max_steps=7, seed=0)
    for a in ref:
        b = tc.rollout()
        assert (a == b).all(), "deterministic dynamics: the two collectors must agree exactly"


def test_seeding_and_live_policy(cmdp6):
    m = cmdp6
    pol = random_policy([2], m.n_states, m.n_actions)
    a = TabularCollector(m, pol, [2, 30], frames_per_batch=8, max_steps=20, seed=11)
    b = TabularCollector(m, pol, [2, 30], frames_per_batch=8, max_steps=20, seed=11)
    c = TabularCollector(m, pol, [2, 30], frames_per_batch=8, max_steps=20, seed=12)
    x, y, z = a.rollout(), b.rollout(), c.rollout()
    assert (x == y).all() and not torch.equal(x["next", "observation"], z["next", "observation"])
    a.set_seed(3), a.reset(), b.set_seed(3), b.reset()
    assert (a.rollout().exclude("collector") == b.rollout().exclude("collector")).all()
    # the live policy table is re-read at every batch
    greedy = torch.randint(0, m.n_actions, (2, m.n_states))
    pol.set_probs(torch.nn.functional.one_hot(greedy, m.n_actions).float())
    td = a.rollout()
    assert torch.equal(td["action"], greedy[torch.arange(2)[:, None, None], td["observation"]])
    pol.set_log_probs(torch.zeros(2, m.n_states, m.n_actions))
    pol.deterministic = True
    td = a.rollout()
    assert (td["action"] == 0).all()
    probs = torch.full((2, m.n_states, m.n_actions), 0.0)
    probs[..., 3] = 1.0
    t = TabularCollector(m, probs, [2, 5], frames_per_batch=3, seed=0)
    assert (t.rollout()["action"] == 3).all()
    probs[..., 3], probs[..., 1] = 0.0, 1.0  # in place: read at the next batch
    assert (t.rollout()["action"] == 1).all()


def test_errors(cmdp6):
    pol = TabularPolicy.uniform(3, cmdp6.n_states, cmdp6.n_actions)
    with pytest.raises(ValueError, match=r"run dims R=\[3\] but batch_size is \[4, 5\]"):
        TabularCollector(cmdp6, pol, [4, 5], frames_per_batch=2)
    with pytest.raises(ValueError, match=r"expected \[\*R, 36, 4\]"):
        TabularCollector(cmdp6, TabularPolicy.uniform(3, 10, 4), [3, 5], frames_per_batch=2)
    with pytest.raises(ValueError, match="frames_per_batch"):
        TabularCollector(cmdp6, pol, [3, 5], frames_per_batch=0)
    with pytest.raises(TypeError, match="endless"):
        len(TabularCollector(cmdp6, pol, [3, 5], frames_per_batch=2))


def test_start_states_follow_a_non_uniform_nu0(cmdp6):
    from dataclasses import replace

    g = torch.Generator().manual_seed(0)
    nu0 = torch.rand(cmdp6.n_states, generator=g, dtype=torch.float64) * (cmdp6.nu0 > 0)
    m = replace(cmdp6, nu0=nu0 / nu0.sum())
    pol = TabularPolicy.uniform(None, m.n_states, m.n_actions)
    B = 20000
    s_env = TabularEnv(m, batch_size=[B], seed=0).reset()["observation"]
    s_col = TabularCollector(m, pol, [B], frames_per_batch=1, seed=0).rollout()["observation"][:, 0]
    for s in (s_env, s_col):
        counts = np.bincount(s.numpy(), minlength=m.n_states).astype(float)
        assert chi2_pvalue(counts, B * m.nu0.numpy()) > 1e-4


def test_state_dict_resume_and_make_torchrl_collector(cmdp6):
    from cirl_rl.tabular.collectors import make_torchrl_collector

    pol = random_policy([2], cmdp6.n_states, cmdp6.n_actions)
    a = TabularCollector(cmdp6, pol, [2, 10], frames_per_batch=6, max_steps=9, seed=1)
    a.rollout()
    st = a.state_dict()
    x = a.rollout()
    b = TabularCollector(cmdp6, pol, [2, 10], frames_per_batch=6, max_steps=9, seed=99)
    b.load_state_dict(st)
    assert (b.rollout() == x).all()
    col = make_torchrl_collector(cmdp6, pol, [2, 10], frames_per_batch=6, max_steps=9, seed=0, total_frames=240)
    batches = list(col)
    assert len(batches) == 2 and layout(batches[0]) == layout(x)


# ----------------------------------------------------------------------------- exploring envs
def _action_law_pvalue(td, probs, run_of, n_envs):
    """Chi-square p-value of the actions given the states against ``probs[R, S, A]`` (pooled over states)."""
    s, a = td["observation"].reshape(-1, n_envs, td.shape[-1]), td["action"].reshape(-1, n_envs, td.shape[-1])
    R, S, A = probs.shape
    counts = np.zeros((R, S, A))
    np.add.at(counts, (np.broadcast_to(run_of[:, None, None], s.shape), s.numpy(), a.numpy()), 1)
    n = counts.sum(-1, keepdims=True)
    expected = n * probs.numpy()
    keep = expected.min(-1) >= 5  # states where every cell has the chi-square's expected count
    stat = (((counts - expected) ** 2 / np.where(expected > 0, expected, 1))[keep]).sum()
    return stats.chi2.sf(stat, keep.sum() * (A - 1))


@pytest.mark.parametrize("kind", ["tabular", "torchrl"])
def test_exploring_envs_act_with_the_mixture(kind, cmdp6):
    """The trailing ``explore_envs`` envs act with ``(1 - eps) pi + eps / A``, the others with ``pi``,
    under both collectors; ``return_log_prob`` gives the behaviour's log-probability."""
    m, R, N, ne, eps, T = cmdp6, 2, 30, 10, 0.8, 20
    g = torch.Generator().manual_seed(5)
    pol = TabularPolicy(torch.randn(R, m.n_states, m.n_actions, generator=g), explore_eps=eps,
                        explore_envs=ne, return_log_prob=True)
    pi = pol.probs().double()
    mixed = pol.behaviour_probs(pi)
    if kind == "tabular":
        col = TabularCollector(m, pol, [R, N], frames_per_batch=T, max_steps=50, seed=1)
        td = torch.cat([col.rollout() for _ in range(8)], -1)
    else:
        td = torch.cat(torchrl_batches(m, pol, [R, N], T, 8, max_steps=50, seed=1), -1)
    run = torch.arange(R)
    on, off = td[:, : N - ne], td[:, N - ne:]
    assert _action_law_pvalue(on, pi, run.numpy(), N - ne) > 1e-4
    assert _action_law_pvalue(off, mixed, run.numpy(), ne) > 1e-4
    assert _action_law_pvalue(off, pi, run.numpy(), ne) < 1e-4  # the mixture is not pi itself
    lp = td["action_log_prob"].double()
    ri = run.view(R, 1, 1).expand_as(td["observation"])
    want = torch.where((torch.arange(N) >= N - ne).view(1, N, 1),
                       mixed.log()[ri, td["observation"], td["action"]], pi.log()[ri, td["observation"], td["action"]])
    torch.testing.assert_close(lp, want, rtol=1e-5, atol=1e-5)


def test_exploration_off_when_greedy_or_zero(cmdp6):
    """``explore_eps=0`` builds no extra row block; a greedy policy does not explore."""
    m = cmdp6
    pol = random_policy([2], m.n_states, m.n_actions, explore_eps=0.0, explore_envs=3)
    assert TabularCollector(m, pol, [2, 5], frames_per_batch=3, seed=0)._nblocks == 2
    greedy = random_policy([2], m.n_states, m.n_actions, explore_eps=0.5, deterministic=True, return_log_prob=True)
    td = TabularCollector(m, greedy, [2, 5], frames_per_batch=30, seed=0).rollout()
    run = torch.arange(2).view(2, 1, 1)
    best = greedy.log_probs.argmax(-1)
    assert (td["action"] == best[run, td["observation"]]).all()
    # the log-probability is the table's, as TabularPolicy.forward writes it in greedy mode
    torch.testing.assert_close(td["action_log_prob"], greedy.log_probs[run, td["observation"], td["action"]])
    with pytest.raises(ValueError, match="explore_eps"):
        random_policy([2], m.n_states, m.n_actions, explore_eps=1.5)


# ----------------------------------------------------------------------------- simulated_occupancy
def truncated_occupancy(cmdp, pi, T):
    """The exact expectation of simulated_occupancy's estimator: ``(1 - gamma) gamma^t Pr(s_t, a_t)`` over the
    steps ``t < T`` of the episodes not yet in an exit, plus ``gamma^(t+1) / A`` per action on entering an exit."""
    P, g, term = cmdp.P.double(), cmdp.gamma, cmdp.terminal
    d = cmdp.nu0.double().expand(pi.shape[:-1]).clone()
    mu = torch.zeros_like(pi, dtype=torch.float64)
    for t in range(T):
        joint = d.unsqueeze(-1) * pi
        mu += (1 - g) * g ** t * joint
        nxt = torch.einsum("...sa,sap->...p", joint, P)
        mu += (g ** (t + 1) * nxt * term).unsqueeze(-1) / cmdp.n_actions
        d = nxt * ~term
    return mu


def random_cmdp(S=7, A=3, seed=0):
    """A random sparse CMDP: 1-3 successors per row (A * M = 9 outcomes, not a power of two), state 0 an exit."""
    from cirl_rl.model.cmdp import TabularCMDP

    rng = np.random.default_rng(seed)
    P = np.zeros((S, A, S))
    for s in range(1, S):
        for a in range(A):
            succ = rng.choice(S, size=rng.integers(1, 4), replace=False)
            P[s, a, succ] = rng.dirichlet(np.ones(len(succ)))
    P[0, :, 0] = 1.0
    nu0 = np.zeros(S)
    nu0[[2, 5]] = [0.3, 0.7]
    return TabularCMDP.from_arrays(P, nu0, np.zeros((S, A)), gamma=0.85, terminal=np.arange(S) == 0)


def test_simulated_alias_rows_are_exact():
    from cirl_rl.tabular.collectors import _alias_rows

    rng = np.random.default_rng(0)
    p = rng.random((50, 16)) * (rng.random((50, 16)) < 0.6)
    p[:, 3] += 0.01                                            # every row has mass
    p[:, 9:] = 0.0                                             # padding cells
    prob, alias = _alias_rows(p.copy())
    law = prob / 16
    for r in range(50):
        np.add.at(law[r], alias[r], (1 - prob[r]) / 16)
    np.testing.assert_allclose(law, p / p.sum(-1, keepdims=True), atol=1e-14)
    assert (prob[p == 0] == 0).all()                           # zero-probability cells are never kept


@pytest.mark.parametrize("case", ["6x6", "random", "zeros"])
def test_simulated_occupancy_converges_to_the_exact_truncated_occupancy(case, cmdp6):
    from cirl_rl.tabular.collectors import simulated_occupancy

    m, T = (cmdp6, 12) if case == "6x6" else (random_cmdp(), 6)    # T short: truncation matters
    pi = torch.softmax(torch.randn(2, m.n_states, m.n_actions, generator=torch.Generator().manual_seed(1)), -1)
    pi = pi.double()
    if case == "zeros":                                        # actions of probability 0 are never taken
        pi[:, :, 1] = 0.0
        pi /= pi.sum(-1, keepdim=True)
    exact = truncated_occupancy(m, pi, T)
    est = simulated_occupancy(m, pi, 400_000, T, seed=0, n_envs=5000, cache=False)
    assert est.shape == exact.shape and est.dtype == torch.float64
    l1 = (est - exact).abs().sum((-1, -2))
    assert (l1 < 0.02).all(), l1                               # ~0.003-0.006 at 400k transitions
    # the mass is exact up to the truncation: 1 - gamma^T on the episodes cut at T, 1 on those that exit
    assert ((est.sum((-1, -2)) - exact.sum((-1, -2))).abs() < 0.01).all()
    if case == "zeros":
        assert (est[:, :, 1][:, ~m.terminal] == 0).all()
    # more transitions, closer (the estimator is consistent)
    est4 = simulated_occupancy(m, pi, 1_600_000, T, seed=1, n_envs=20000, cache=False)
    assert (est4 - exact).abs().sum((-1, -2)).mean() < 0.75 * l1.mean() + 1e-3


def test_simulated_occupancy_seeded_and_runs_independent(tiny_cmdp):
    from cirl_rl.tabular.collectors import simulated_occupancy

    pi = torch.full((3, tiny_cmdp.n_states, tiny_cmdp.n_actions), 0.25, dtype=torch.float64)
    a = simulated_occupancy(tiny_cmdp, pi, 20000, 30, seed=5, n_envs=500, cache=False)
    b = simulated_occupancy(tiny_cmdp, pi, 20000, 30, seed=5, n_envs=500, cache=False)
    c = simulated_occupancy(tiny_cmdp, pi, 20000, 30, seed=6, n_envs=500, cache=False)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert not torch.equal(a[0], a[1]) and not torch.equal(a[1], a[2])   # same policy, own samples per run
    # the runs' errors are independent: their mean is closer to the truth than a single run (over many seeds)
    exact = truncated_occupancy(tiny_cmdp, pi, 30)
    errs = torch.stack([simulated_occupancy(tiny_cmdp, pi, 5000, 30, seed=s, n_envs=200, cache=False) - exact
                        for s in range(40)])                   # [seeds, R, S, A]
    corr = torch.corrcoef(errs[..., 0, 0].T)                   # between runs, one entry
    assert corr[~torch.eye(3, dtype=torch.bool)].abs().max() < 0.5
    # an unbatched policy [S, A] gives an unbatched estimate
    assert simulated_occupancy(tiny_cmdp, pi[0], 2000, 30, seed=0, cache=False).shape == pi.shape[1:]


def test_simulated_occupancy_on_a_hard_to_reach_exit():
    """The corridor of tests/test_input_bugs.py, short enough that some episodes reach the exit within
    max_steps and most do not: both the truncated mass and the exit tails are right."""
    from cirl_rl.model.cmdp import TabularCMDP
    from cirl_rl.model.world import world_from_dict
    from cirl_rl.tabular.collectors import simulated_occupancy

    n = 12
    w = world_from_dict({"gridsize": 1, "dimensions": [0, n - 1], "offset": [0, (n - 1) / 2], "noise": 0.05,
                         "actions": [[0, -1], [1, 0], [0, 1], [-1, 0]], "exits": [[[0, n - 1], [0, n - 1]]],
                         "obstacles": {}, "nu0": [[0, 0]], "gamma": 0.9}, source="corridor")
    cmdp = TabularCMDP.from_world(w)
    pi = torch.full((2, cmdp.n_states, cmdp.n_actions), 0.25, dtype=torch.float64)
    pi[1, :, 2], pi[1, :, [0, 1, 3]] = 0.7, 0.1                # run 1 walks towards the exit
    exact = truncated_occupancy(cmdp, pi, 20)
    est = simulated_occupancy(cmdp, pi, 400_000, 20, seed=0, n_envs=2000, cache=False)
    exit_state = int(cmdp.terminal.nonzero()[0])
    assert 1e-4 < exact[1, exit_state].sum() < 0.5             # the exit is reached, rarely
    assert (est - exact).abs().sum((-1, -2)).max() < 0.02
    torch.testing.assert_close(est[:, exit_state].sum(), exact[:, exit_state].sum(), atol=5e-3, rtol=0)


def test_simulated_occupancy_without_truncation(tiny_cmdp):
    from cirl_rl.model import exact
    from cirl_rl.tabular.collectors import simulated_occupancy

    pi = torch.full((1, tiny_cmdp.n_states, tiny_cmdp.n_actions), 0.25, dtype=torch.float64)
    est = simulated_occupancy(tiny_cmdp, pi, 400_000, None, seed=0, cache=False)
    mu = exact.occupancy(tiny_cmdp.P, tiny_cmdp.nu0, pi, tiny_cmdp.gamma)
    assert (est - mu).abs().sum() < 0.06                       # ~0.02: long random-walk episodes
    assert abs(float(est.sum()) - 1.0) < 1e-9                  # every episode ends in the exit or at gamma^t < 1e-17
    with pytest.raises(ValueError, match="probability 0"):
        simulated_occupancy(tiny_cmdp, pi * 0, 1000, 10, cache=False)


@pytest.mark.parametrize("explore", [0, 3])
def test_both_cdf_layouts_draw_the_same_batches(cmdp6, monkeypatch, explore):
    """Small tables gather columns of the joint cdf, large ones draw the action then the successor
    (collectors._SPLIT_LAYOUT_BYTES): the same comparisons of the same numbers, so the same draws, bit for bit,
    with and without exploring envs and with a policy that rules actions out (in the middle and at the end)."""
    import cirl_rl.tabular.collectors as col
    from cirl_rl.tabular.policy import TabularPolicy

    lp = torch.log_softmax(torch.randn(2, 36, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64), -1)
    lp[0, 3, 1] = -float("inf")  # an impossible action in the middle
    lp[1, 5, 3] = lp[1, 5, 2] = -float("inf")  # the last two actions impossible: the tail of the cdf moves
    out = {}
    for name, limit in (("columns", 1 << 40), ("split", 0)):
        monkeypatch.setattr(col, "_SPLIT_LAYOUT_BYTES", limit)
        pol = TabularPolicy(lp.clone(), explore_eps=0.3 if explore else 0.0, explore_envs=explore)
        c = col.TabularCollector(cmdp6, pol, batch_size=[2, 5 + explore], frames_per_batch=7, max_steps=12, seed=3)
        assert c._split == (name == "split")
        out[name] = [c.next() for _ in range(4)]
    for a, b in zip(out["columns"], out["split"]):
        for k in ("observation", "action", ("next", "observation"), "step_count", ("next", "terminated")):
            assert torch.equal(a[k], b[k]), k


@pytest.mark.parametrize("cdf_layout", ["columns", "split"])
def test_one_step_joint_law_of_action_and_successor(cmdp6, monkeypatch, cdf_layout):
    """The drawn (a, s') given s follows pi(a|s) P(s'|s, a) exactly (chi-square per run and visited state), in
    both cdf layouts, with actions ruled out in the middle and at the end of a row and a tiny-probability one."""
    import cirl_rl.tabular.collectors as col

    monkeypatch.setattr(col, "_SPLIT_LAYOUT_BYTES", 0 if cdf_layout == "split" else 1 << 40)
    m, R, N = cmdp6, 2, 6000
    S, A = m.n_states, m.n_actions
    lp = torch.log_softmax(torch.randn(R, S, A, generator=torch.Generator().manual_seed(5), dtype=torch.float64), -1)
    lp[0, :, 1] = -float("inf")                      # a middle action ruled out everywhere in run 0
    lp[1, :, 3] = -float("inf")                      # the last action ruled out everywhere in run 1
    lp[1, :, 0] = -12.0                              # and a tiny-probability first action
    pol = TabularPolicy(torch.log_softmax(lp, -1))
    tc = TabularCollector(m, pol, [R, N], frames_per_batch=1, max_steps=50, seed=11)
    assert tc._split == (cdf_layout == "split")
    td = torch.cat([tc.rollout() for _ in range(8)], -1)              # 8 steps: envs spread over the states
    s, a, s2 = (td[k].reshape(R, -1).numpy() for k in ("observation", "action", ("next", "observation")))
    P = m.P.double().numpy()                                           # [S, A, S]
    pi = pol.probs().double().numpy()
    for r in range(R):
        assert not (pi[r][s[r], a[r]] == 0).any(), "drew an action of probability 0"
        for st in np.unique(s[r]):
            sel = s[r] == st
            counts = np.zeros((A, S))
            np.add.at(counts, (a[r][sel], s2[r][sel]), 1)
            expected = sel.sum() * pi[r, st][:, None] * P[st]
            assert (counts[expected == 0] == 0).all(), "drew an outcome of probability 0"
            o, e = counts.ravel(), expected.ravel()
            big = e >= 5
            if big.sum() >= 2:
                # the well-filled cells: chi-square given their total; the rarely drawn rest: its count is
                # binomial with mean rest_e (tail probabilities both ways, where the chi-square would not hold)
                eb = e[big] * o[big].sum() / e[big].sum()
                assert stats.chi2.sf(((o[big] - eb) ** 2 / eb).sum(), big.sum() - 1) > 1e-4, (r, st)
                rest_o, rest_e = o[~big].sum(), e[~big].sum()
                assert stats.poisson.sf(rest_o - 1, rest_e) > 1e-4 and stats.poisson.cdf(rest_o, rest_e) > 1e-4, (r, st)
