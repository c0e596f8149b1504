"""Why the thesis's Q-CIRL (a free ``Q_r[S, A]``) does not learn ``xi``, from the exact model: which of the rewards
that explain the expert each selection rule picks, and its ``xi``.

    python bench/bench_qcirl_identification.py                  # the 6x6 world
    python bench/bench_qcirl_identification.py --world envs/lab_maze.json

Every reward ``r = beta log pi_E + xi Psi + (I - gamma P) V`` (any ``xi``, any potential ``V``) makes the expert
soft-optimal (eq. (2.23) with ``pi = pi_E``). A learner whose reward can be any function of ``(s, a)`` is
therefore told nothing about ``xi`` by the data; its objective's regulariser decides. The script solves, for each
rule, ``min over (xi >= 0, V)`` of the rule's norm of ``r``, and prints the ``xi`` and the EPIC distance
(``metrics.epic_distance``) of the reward it picks:

* least squares on the expert's occupancy ``mu_E``: what IQ-Learn's chi2 term ``E_{mu_E}[r^2] / (4 alpha)``
  (eq. (2.27)) selects;
* least squares and least L1 over uniform ``(s, a)``.

Then the same question for the state features without the constrained cells (the default Q-CIRL's reward head,
``reward.features: states_unconstrained``): the dimension of the set of ``(w, xi, V)`` that explain the expert, and
how far ``xi`` can move in it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="envs/gridworld_6x6.json")
    ap.add_argument("--beta", type=float, default=0.1)
    args = ap.parse_args(argv)

    import cvxpy as cp
    import torch

    from cirl_rl.model.cmdp import TabularCMDP
    from cirl_rl.model.constrained import dual_ascent_expert
    from cirl_rl.model.features import make_features
    from cirl_rl.model.metrics import epic_distance
    from cirl_rl.model.world import load_world

    cmdp = TabularCMDP.from_world(load_world(args.world))
    if cmdp.Psi.shape[-1] != 1:
        raise SystemExit(f"{args.world}: this script handles one constraint; the world has {cmdp.Psi.shape[-1]}")
    sol = dual_ascent_expert(cmdp, args.beta)
    S, A, g = cmdp.n_states, cmdp.n_actions, cmdp.gamma
    P = cmdp.P.double().numpy().reshape(S * A, S)
    Psi = cmdp.Psi[..., 0].double().numpy().reshape(-1)
    base = args.beta * np.log(np.clip(sol.pi.double().numpy(), 1e-300, None)).reshape(-1)
    shaping = np.repeat(np.eye(S), A, 0) - g * P                              # (I - gamma P) V, [S*A, S]
    mu = sol.mu.double().numpy().reshape(-1)
    mu = mu / mu.sum()
    xi_E = float(sol.xi.flatten()[0])
    print(f"{args.world}: {S} states x {A} actions, the expert's xi = {xi_E:.4f} (beta {args.beta})")

    def pick(norm: str, weight: np.ndarray) -> tuple[float, float]:
        xi, V = cp.Variable(nonneg=True), cp.Variable(S)
        r = base + xi * Psi + shaping @ V
        obj = cp.sum(cp.multiply(weight, cp.abs(r))) if norm == "l1" else cp.sum(cp.multiply(weight, cp.square(r)))
        cp.Problem(cp.Minimize(obj)).solve()
        rv = torch.as_tensor((base + xi.value * Psi + shaping @ V.value).reshape(S, A))
        return float(xi.value), float(epic_distance(rv, cmdp.r, cmdp.P, g))

    uniform = np.full(S * A, 1.0 / (S * A))
    for name, norm, weight in (("least squares on mu_E (IQ-Learn's chi2 term)", "l2", mu),
                               ("least squares, uniform (s, a)", "l2", uniform),
                               ("least L1, uniform (s, a)", "l1", uniform)):
        xi, epic = pick(norm, weight)
        print(f"  {name:48s} xi {xi:7.4f} ({xi / xi_E:6.1%} of the expert's)   EPIC to r_E {epic:.4f}")

    F = make_features("states_unconstrained", cmdp).double().numpy().reshape(S * A, -1)
    F = F[:, (F != 0).any(0)]
    X = np.concatenate([F, -Psi[:, None], -shaping], 1)                      # F w - xi Psi - (I - gamma P) V
    sv = np.linalg.svd(X, compute_uv=False)
    rank = int((sv > 1e-9 * sv[0]).sum())
    _, _, vt = np.linalg.svd(X)
    null = vt[rank:]
    xi_dirs = np.abs(null[:, F.shape[1]]) > 1e-9
    print(f"state features without the constrained cells: the explanations (w, xi, V) form a {null.shape[0]}-"
          f"dimensional set; {int(xi_dirs.sum())} of its directions move xi (the constant reward: w - t on every "
          f"unconstrained state with xi + t is the same game up to a constant)")


if __name__ == "__main__":
    main()
