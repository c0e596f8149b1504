"""Plain SGDA-CIRL and Q-CIRL iterations in the style of the thesis's appendix A / §3.4.4-3.4.5 (the speed
baselines).

Per-step Python rollouts through the registered Gymnasium env, made with ``gymnasium.make`` as
in appendix A.1 (``generate_until_done``: one ``env.step`` at a time, the agent drawing ``a ~ pi(.|s)`` with ``rng.choice``, rows appended to a buffer), a
transition buffer of index arrays, ``np.add.at`` for the Q gradient, NPG in probability space.
One run. This is deliberately the thesis's structure, not an optimised numpy program: it is what
``bench/bench_sgda.py`` compares the fused torch trainer against. ``env=None`` swaps the gym env
for an inline numpy sampler (a leaner loop, reported too).

:class:`ThesisStyleQCIRL` is Algorithm 3 the same way: the expert batch drawn from the demonstrations
(``expert.buffer.get_batch``, appendix A.1), the policy buffer stepped through the env, the Q-learning
step on ``Q_Psi`` with ``np.add.at`` (eq. (2.30)-(2.31)), the ``xi`` step (eq. (2.32)), the IQ-Learn step
on ``Q_r`` through torch autograd as appendix A.3's ``q_update_torch_grad`` (eq. (2.33)), and the soft
policy of ``Q_r - xi^T Q_Psi`` (eq. (2.5), (2.24)). ``bench/bench_qcirl.py`` compares against it.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.special import logsumexp


class ThesisStyleSGDA:
    """One SGDA-CIRL run, eq. (2.17)-(2.21), written as in the thesis's ``gda_model_free_update``."""

    def __init__(self, P, nu0, Phi, Psi, b, terminal, gamma, beta, eta_q, eta_pi, eta_w, eta_xi,
                 radius, sigma_E, batch_size=20, max_steps=10, seed=0, env=None):
        self.P, self.nu0, self.Phi, self.Psi = P, nu0, Phi, Psi   # [S,A,S], [S], [S,A,D], [S,A,K]
        self.b, self.terminal, self.gamma, self.beta = b, terminal, gamma, beta
        self.eta_q, self.eta_pi, self.eta_w, self.eta_xi, self.radius = eta_q, eta_pi, eta_w, eta_xi, radius
        self.sigma_E = sigma_E                                   # Phi^T mu_E_hat, [D]
        self.batch_size, self.max_steps = batch_size, max_steps
        S, A = P.shape[:2]
        self.cdf_P = np.cumsum(P, axis=-1)
        self.cdf_nu0 = np.cumsum(nu0)
        self.q = np.zeros((S, A))
        self.policy = np.full((S, A), 1.0 / A)
        self.w = np.zeros(Phi.shape[-1])
        self.xi = np.zeros(Psi.shape[-1])
        self.rng = np.random.default_rng(seed)
        self.env = env
        if env is not None:
            env.reset(seed=seed)

    # --------------------------------------------------------------- buffer (generate_until_done)
    def generate(self):
        if self.env is None:
            return self._generate_inline()
        rows, env, rng, A = [], self.env, self.rng, self.policy.shape[1]
        for _ in range(self.batch_size):
            s, _ = env.reset()
            for t in range(self.max_steps):
                a = int(rng.choice(A, p=self.policy[s]))       # agent.sample_action(observation)
                s2, _r, term, trunc, _info = env.step(a)
                rows.append((s, a, s2, term, t))
                s = s2
                if term or trunc:
                    break
        arr = np.array(rows)
        return arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3].astype(bool), arr[:, 4]

    def _generate_inline(self):
        rows = []
        rng = self.rng
        for _ in range(self.batch_size):
            s = int(np.searchsorted(self.cdf_nu0, rng.random()))
            for t in range(self.max_steps):
                a = int(np.searchsorted(np.cumsum(self.policy[s]), rng.random()))
                s2 = int(np.searchsorted(self.cdf_P[s, a], rng.random()))
                d = bool(self.terminal[s2])
                rows.append((s, a, s2, d, t))
                s = s2
                if d:
                    break
        arr = np.array(rows)
        return arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3].astype(bool), arr[:, 4]

    # --------------------------------------------------------------- one iteration
    def pi_values(self, q):
        logp = np.log(self.policy)
        return (self.policy * (q - self.beta * logp)).sum(-1)

    def update(self):
        s, a, s_next, d, t = self.generate()
        r = self.Phi @ self.w - self.Psi @ self.xi               # [S, A]
        # primal: soft Q-learning step (eq. 2.17, 2.19)
        q_grad = np.zeros_like(self.q)
        v = self.pi_values(self.q)
        v_exit = self.pi_values(r) / (1 - self.gamma)
        next_v = np.where(d, v_exit[s_next], v[s_next])
        targets = r[s, a] + self.gamma * next_v
        np.add.at(q_grad, (s, a), self.q[s, a] - targets)
        self.q = self.q - self.eta_q * q_grad / len(s)
        # NPG (eq. 2.10)
        logits = (1 - self.eta_pi * self.beta / (1 - self.gamma)) * np.log(self.policy) \
            + self.eta_pi * self.q / (1 - self.gamma)
        self.policy = np.exp(logits - logsumexp(logits, axis=-1, keepdims=True))
        # dual: Monte Carlo gradients (eq. 2.18) with the exit tail
        n_ep = self.batch_size
        g = (1 - self.gamma) * self.gamma ** t
        mu = np.zeros_like(self.q)
        np.add.at(mu, (s, a), g)
        tail = np.zeros(self.q.shape[0])
        np.add.at(tail, s_next[d], self.gamma ** (t[d] + 1))
        mu = (mu + tail[:, None] / mu.shape[1]) / n_ep
        grad_w = np.einsum("sad,sa->d", self.Phi, mu) - self.sigma_E
        self.w = self.w - self.eta_w * grad_w
        nrm = np.linalg.norm(self.w)
        if nrm > self.radius:
            self.w = self.w * (self.radius / nrm)
        grad_xi = (1 - self.gamma) * self.b - np.einsum("sak,sa->k", self.Psi, mu)
        self.xi = np.maximum(0.0, self.xi - self.eta_xi * grad_xi)


class ThesisStyleQCIRL:
    """One Q-CIRL run, Algorithm 3, written as the thesis's framework did (numpy arrays, per-step env
    rollouts, the IQ-Learn update by torch autograd as in appendix A.3).

    ``expert``: a list of expert trajectories, each an ``[n, 4]`` int array of rows ``(s, a, s', d)``.
    Hyperparameters as Table B.1 (``loss_type="value_expert"``, ``div_method="chi2"``, ``alpha_chi2``,
    ``use_targets=True``).
    """

    def __init__(self, P, nu0, Psi, b, terminal, gamma, beta, eta_qr, eta_qc, eta_xi, expert, alpha=0.5,
                 batch_size=20, max_steps=10, seed=0, env=None):
        self.P, self.nu0, self.Psi, self.b, self.terminal = P, nu0, Psi, b, terminal   # [S,A,S], [S], [S,A,K]
        self.gamma, self.beta, self.alpha = gamma, beta, alpha
        self.eta_qr, self.eta_qc, self.eta_xi = eta_qr, eta_qc, eta_xi
        self.expert = expert
        self.batch_size, self.max_steps = batch_size, max_steps
        S, A = P.shape[:2]
        self.cdf_P, self.cdf_nu0 = np.cumsum(P, axis=-1), np.cumsum(nu0)
        self.q_r = np.zeros((S, A))
        self.q_c = np.zeros(Psi.shape)
        self.xi = np.zeros(Psi.shape[-1])
        self.policy = np.full((S, A), 1.0 / A)
        self.rng = np.random.default_rng(seed)
        self.env = env
        if env is not None:
            env.reset(seed=seed)

    generate = ThesisStyleSGDA.generate
    _generate_inline = ThesisStyleSGDA._generate_inline

    def expert_batch(self):
        """``expert.buffer.get_batch(batch_size)``: random whole trajectories, rows stacked."""
        idx = self.rng.choice(len(self.expert), size=self.batch_size)
        arr = np.concatenate([self.expert[i] for i in idx], axis=0)
        return arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3].astype(bool)

    # --------------------------------------------------------------- appendix A.3
    def q_update_torch_grad(self, s, a, s_next, d):
        """One IQ-Learn step on ``Q_r`` (``loss_type="value_expert"``, chi2, ``use_targets=True``)."""
        q_values = torch.tensor(self.q_r, requires_grad=True)
        s, a, s_next = torch.as_tensor(s), torch.as_tensor(a), torch.as_tensor(s_next)
        d = torch.as_tensor(d, dtype=torch.float64)
        is_expert = torch.ones(s.shape[0], dtype=torch.bool)
        values = self.beta * torch.logsumexp(q_values / self.beta, dim=1)
        current_q = q_values[s, a]
        next_v = values[s_next]
        current_v = values[s]
        with torch.no_grad():
            y = (1 - d) * self.gamma * next_v
        r = (current_q - y)[is_expert]
        with torch.no_grad():
            grad_phi = 1 - r / (2 * self.alpha)            # phi(x) = x - x^2 / (4 alpha)
        loss = (grad_phi * r).mean()
        value_loss = (current_v - y)[is_expert].mean()
        loss = loss - value_loss
        loss.backward()
        self.q_r -= self.eta_qr * -q_values.grad.numpy()          # A.3: q_r -= eta_qr * np.array(-q_values.grad)
        return {"total_loss": loss.item(), "value_loss": value_loss.item()}

    # --------------------------------------------------------------- one iteration
    def update(self):
        s_e, a_e, s2_e, d_e = self.expert_batch()                 # sample a batch from D_E
        s, a, s_next, d, t = self.generate()                      # the policy buffer B_pi
        g = self.gamma
        # Q-learning step on Q_Psi, eq. (2.30)-(2.31)
        v_c = np.einsum("sa,sak->sk", self.policy, self.q_c)
        targets = self.Psi[s, a] + ((1 - d) * g)[:, None] * v_c[s_next]
        weights = ((1 - g) * g ** t / self.batch_size)[:, None]
        q_grad = np.zeros_like(self.q_c)
        np.add.at(q_grad, (s, a), weights * (self.q_c[s, a] - targets))
        self.q_c = self.q_c - self.eta_qc * q_grad
        # xi step, eq. (2.32): Monte Carlo cost expectation with the exit tail
        mu = np.zeros_like(self.q_r)
        np.add.at(mu, (s, a), (1 - g) * g ** t)
        tail = np.zeros(mu.shape[0])
        np.add.at(tail, s_next[d], g ** (t[d] + 1))
        mu = (mu + tail[:, None] / mu.shape[1]) / self.batch_size
        grad_xi = (1 - g) * self.b - np.einsum("sak,sa->k", self.Psi, mu)
        self.xi = np.maximum(0.0, self.xi - self.eta_xi * grad_xi)
        # IQ-Learn step on Q_r, eq. (2.33), appendix A.3
        self.q_update_torch_grad(s_e, a_e, s2_e, d_e)
        # soft policy of Q = Q_r - xi^T Q_Psi, eq. (2.5), (2.24)
        logits = (self.q_r - self.q_c @ self.xi) / self.beta
        self.policy = np.exp(logits - logsumexp(logits, axis=-1, keepdims=True))
