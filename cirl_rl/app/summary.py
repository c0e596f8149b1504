"""``summary.json``, its printout and the figures: the final metrics per run and as mean ± std, time to
accuracy, convergence, and the keys every learner writes (:data:`SUMMARY_KEYS`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.io import atomic_write_json, atomic_write_text
from .lazy import torch
from .setup import pm5_convergence

if TYPE_CHECKING:

    from ..core.trainer import CIRLTrainer


def _stats(x: np.ndarray) -> dict[str, Any]:
    x = np.asarray(x, dtype=np.float64)
    return {"per_run": x.tolist(), "mean": float(x.mean()), "std": float(x.std())}  # std over runs, ddof 0



#: the keys every learner's ``summary.json`` has (``tests/test_learners.py`` holds each registered learner to them)
SUMMARY_KEYS = ("algorithm", "learner", "config_name", "world", "runs", "iterations", "stop_reason",
                "time_per_iteration_s", "metrics")



def common_summary(trainer: CIRLTrainer) -> dict[str, Any]:
    """The part of ``summary.json`` every learner writes (:data:`SUMMARY_KEYS`): who, on what, how long, why it
    stopped, and ``metrics``: the final value of each metric its evaluation records, per run and as mean ± std."""
    h = trainer.history
    tpi = trainer.time_per_iteration
    return {
        "algorithm": trainer.name,
        "learner": trainer.parts.learner,
        "config_name": trainer.cfg.get("config_name"),
        "world": str(trainer.cfg.world),
        "runs": trainer.R,
        "iterations": int(trainer.iteration),
        "stop_reason": trainer.stop_reason,
        "time_per_iteration_s": {"all_runs": tpi, "per_run": tpi / trainer.R},
        "metrics": {k: _stats(np.asarray(h[k][-1], dtype=np.float64)) for k in trainer.parts.evaluation.metric_names
                    if h.get(k)},
    }



def summarise(trainer: CIRLTrainer) -> dict[str, Any]:
    """``summary.json``: final metrics per run and as mean ± std (Table 4.2 / the issue's list)."""
    h = trainer.history
    steps = np.asarray(h["iteration"])
    final = {k: np.asarray(h[k][-1]) for k in h if k != "iteration"}
    l1 = np.stack(h["occupancy_l1"])
    conv = pm5_convergence(l1, steps) if len(steps) > 1 else np.zeros(trainer.R, dtype=np.int64)
    st = trainer.reward_is_state_only
    tpi = trainer.time_per_iteration
    return {
        **common_summary(trainer),
        "reported_iterate": trainer.averaging_rule(),
        "reward_gap": _stats(final["reward_gap"]),
        "occupancy_l1_exact_expert": _stats(final["occupancy_l1"]),
        "occupancy_l1_empirical_expert": _stats(final["occupancy_l1_empirical"]),
        "reward_distance": {**_stats(final["reward_distance"]),
                            "measured_over": "state vector r[S] (state-only features)" if st
                            else "state-action vector r[S*A]",
                            "definition": "min_k ||r - (r_E + k)||_2 (Table 4.2): the norm of the centred difference"},
        "epic": {**_stats(final["epic"]), **_epic_references(trainer)},
        "constraint_violation": _stats(final["constraint_violation"]),
        "best_response_occupancy_l1": {**_stats(_best_response_l1(trainer)),
                                       "meaning": "occupancy L1 to the exact expert of the soft-optimal policy for the "
                                                  "learned r = Phi w - Psi xi (0: the expert is optimal for it)"},
        "iterations_to_convergence_pm5": {**_stats(conv), "rule": "per run: first evaluation after which occupancy L1 "
                                          "stays within +-5% of its final value (thesis §4.2.1)"},
        "iterations_to_convergence_pm5_mean_curve": int(pm5_convergence(l1.mean(1, keepdims=True), steps)[0])
        if len(steps) > 1 else 0,
        # the thesis scored against the Monte Carlo expert of eq. (2.9) (§4.1.4): the same rule on that L1
        "iterations_to_convergence_pm5_empirical_expert": {
            **_stats(pm5_convergence(np.stack(h["occupancy_l1_empirical"]), steps) if len(steps) > 1
                     else np.zeros(trainer.R)),
            "rule": "as iterations_to_convergence_pm5, on the occupancy L1 to the empirical expert (eq. 2.9), "
                    "the metric of the thesis's §4.1.4"},
        "time_per_iteration_s": {"all_runs": tpi, "per_run": tpi / trainer.R},
        "expert_sample_error_l1": _stats(
            (trainer.expert_mu_hat - trainer.expert.mu).abs().sum((-1, -2)).numpy()),
        **_accuracy(trainer, steps),
        **_calibration(trainer),
        **_per_run_settings(trainer.cfg),
        **convergence_summary(trainer),
    }



def _calibration(trainer: CIRLTrainer) -> dict[str, Any]:
    """``expert_calibration``: what ``expert.calibrate: budget`` did to the dual target (none when off)."""
    cal = getattr(trainer.parts.state, "calibration", None)
    return {} if cal is None else {"expert_calibration": cal.summary(trainer.parts.budget.to(cal.lam.dtype))}


def convergence_summary(trainer) -> dict[str, Any]:
    """``convergence``: where each run met the stopping rule (``hooks.converge``), and the rule; none when off."""
    from ..core.hooks import ConvergenceHook

    hook = next((h for h in trainer.hooks if isinstance(h, ConvergenceHook)), None)
    if hook is None:
        return {}
    at = hook.converged_at if hook.converged_at is not None else np.full(trainer.R, -1)
    return {"convergence": {
        "converged_at": [None if x < 0 else int(x) for x in at], "stopped_at": int(trainer.iteration),
        "stop_reason": trainer.stop_reason,
        "rule": f"per run: the first check at which w (the reported reward weights; Q-CIRL: the reported policy) and "
                f"xi have each moved by <= {hook.tol:g} of their L1 size (xi: of max(||xi||, 1)) at every one of the "
                f"last {hook.window} checks, {hook.every} iterations apart, after >= {hook.min_iter} iterations"
                + (f", with the latest evaluation's {hook.require} <= {hook.require_max:g}" if hook.require else "")
                + "; training stops when every run has (max_iter is the cap)"}}



def _per_run_settings(cfg) -> dict[str, Any]:
    """``settings_per_run``: the value each run had of every per-run key the config gives as a list (none: no entry,
    so a config of scalars writes the same summary as before per-run keys existed)."""
    from ..core.schema import get_dotted, list_valued, per_run_values

    keys = list_valued(cfg)
    if not keys:
        return {}
    R = int(cfg.runs)
    return {"settings_per_run": {k: per_run_values(get_dotted(cfg, k), R).tolist() for k in keys}}



#: the thesis's final values (Table 4.2), by the learner's ``thesis`` key: the default time-to-accuracy targets
THESIS_FINAL = {"gda": {"occupancy_l1": 0.144, "reward_distance": 0.427, "reward_distance_space": "state"},
                "sgda": {"occupancy_l1": 0.112, "reward_distance": 0.4048, "reward_distance_space": "state"},
                "q": {"occupancy_l1": 0.058, "reward_distance": 2.687, "reward_distance_space": "state_action"}}



def _accuracy(trainer: CIRLTrainer, steps: np.ndarray) -> dict[str, Any]:
    """The zero-reward ceiling of the reward distance and the time-to-accuracy figures of ``summary.json``."""
    from ..core.hooks import time_to_accuracy
    from ..model import metrics
    from .registry import learner

    r_E = trainer.expert.r.double()
    zero = torch.zeros_like(r_E)
    st = trainer.reward_is_state_only
    ceiling = float(metrics.reward_distance(metrics.state_reward(zero), metrics.state_reward(r_E)) if st
                    else metrics.reward_distance(zero, r_E))
    thesis = THESIS_FINAL[learner(trainer.parts.learner).thesis or "sgda"]
    # the thesis's reward-distance threshold in the space this learner's distance is measured in: Q-CIRL's 2.687 is
    # over (s, a); a state-only reward is scored as a state vector, whose thesis threshold is SGDA-CIRL's
    space = "state" if st else "state_action"
    dist_ref = thesis if thesis["reward_distance_space"] == space else THESIS_FINAL["sgda" if st else "q"]
    targets = {"occupancy_l1": trainer.cfg.summary.target_occupancy_l1 or thesis["occupancy_l1"],
               "reward_distance": trainer.cfg.summary.target_reward_distance or dist_ref["reward_distance"],
               "epic": float(trainer.cfg.summary.target_epic)}
    rules = {"occupancy_l1": f"the thesis's final value for {trainer.name}",
             "reward_distance": f"the thesis's final value over the {'state vector' if st else '(s, a) table'}, "
                                f"the space this reward is scored in",
             "epic": "summary.target_epic"}
    h = trainer.history
    r = trainer.output_reward().double()
    out: dict[str, Any] = {"reward_distance_zero_reward": {
        "value": ceiling, "meaning": "the reward distance of the all-zero reward on the same definition: the ceiling "
                                     "a reward that recovered nothing scores"}}
    # both views for every algorithm, so that state-only and state-action learners compare on the same footing
    for name, f in (("state_vector", metrics.state_reward), ("state_action", lambda x: x)):
        out[f"reward_distance_{name}"] = {
            **_stats(metrics.reward_distance(f(r), f(r_E)).numpy()),
            "zero_reward": float(metrics.reward_distance(f(zero), f(r_E))),
            "measured_over": "r[S] (the mean over actions)" if name == "state_vector" else "r[S*A]"}
    per = {}
    for k, target in targets.items():
        t = time_to_accuracy(np.stack(h[k]), steps, float(target))
        per[k] = t
        out[f"iterations_to_{k}"] = {"target": float(target), "per_run": [None if np.isnan(x) else int(x) for x in t],
                                     "mean": float(np.nanmean(t)) if np.isfinite(t).any() else None,
                                     "runs_reached": int(np.isfinite(t).sum()),
                                     "rule": f"first evaluation after which the run stays at or below the target "
                                             f"(default: {rules[k]})"}
    # the policy's accuracy and the shaping-invariant reward's: the thesis's distance stays a secondary figure,
    # since a recovered reward is only defined up to a potential (docs/results.md, "Two reward distances")
    both = np.fmax(per["occupancy_l1"], per["epic"])
    both = np.where(np.isnan(per["occupancy_l1"]) | np.isnan(per["epic"]), np.nan, both)
    out["iterations_to_accuracy"] = {"per_run": [None if np.isnan(x) else int(x) for x in both],
                                     "max": None if np.isnan(both).any() else int(np.max(both)),
                                     "rule": "the occupancy L1 and EPIC targets above both reached and kept"}
    return out



def _epic_references(trainer: CIRLTrainer) -> dict[str, Any]:
    """What EPIC values mean on this world: a random reward's (``N(0, 1)`` per ``(s, a)``, mean of 20) and the true
    reward's under a random potential shaping (0 up to rounding: the invariance itself)."""
    from ..model import metrics

    cm, r_E = trainer.cmdp, trainer.expert.r.double()
    g = torch.Generator().manual_seed(0)
    rand = torch.randn(20, *r_E.shape, generator=g, dtype=torch.float64)
    phi = torch.randn(cm.n_states, generator=g, dtype=torch.float64) * float(r_E.abs().max())
    shaped = r_E.unsqueeze(-1) + cm.gamma * phi.view(1, 1, -1) - phi.view(-1, 1, 1)
    return {"random_reward": float(metrics.epic_distance(rand, r_E, cm.P, cm.gamma, sas=False).mean()),
            "true_reward_shaped": float(metrics.epic_distance(shaped, r_E, cm.P, cm.gamma, sas=True)),
            "definition": "EPIC (Gleave et al., 2021): Pearson distance of the canonically shaped rewards over "
                          "s ~ U(S), a ~ U(A), s' ~ P; invariant to potential shaping and scale, in [0, 1]"}



def _best_response_l1(trainer: CIRLTrainer) -> np.ndarray:
    """:func:`~cirl_rl.model.metrics.best_response_l1` of the reported reward and the last ``xi``, per run."""
    from ..model.metrics import best_response_l1

    cm = trainer.cmdp
    if np.ndim(trainer.beta):  # one beta per run: each group of equal values in one call
        r, out = trainer.lagrangian_reward(), np.empty(trainer.R)
        for b in np.unique(trainer.beta):
            idx = np.flatnonzero(trainer.beta == b)
            out[idx] = best_response_l1(cm.P, cm.nu0, r[idx], trainer.expert.mu, cm.gamma, float(b)).numpy()
        return out
    return best_response_l1(cm.P, cm.nu0, trainer.lagrangian_reward(), trainer.expert.mu, cm.gamma,
                            trainer.beta).numpy()



def write_outputs(trainer: CIRLTrainer, out: Path, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Resolved config, ``summary.json`` and figures into ``out`` (the checkpoint and events come from hooks)."""
    out.mkdir(parents=True, exist_ok=True)
    import yaml

    atomic_write_text(out / "config.yaml", yaml.safe_dump(trainer.cfg.to_dict(), sort_keys=False))
    summary = summarise(trainer)
    if extra:
        summary["info"] = extra
    atomic_write_json(out / "summary.json", summary)
    if trainer.cfg.output.get("figures", True):
        write_figures(trainer, out)
    return summary



def write_figures(trainer: CIRLTrainer, out: Path) -> None:
    """Learned reward and policy (as Figs. 4.3 / 4.6), expert beside it, and training curves."""
    from ..model.plotting import plot_comparison, plot_curves

    world = trainer.cmdp.world
    h = trainer.history
    l1, dist = h["occupancy_l1"][-1], h["reward_distance"][-1]
    R_all, pi_all = trainer.output_reward().to(torch.float64), trainer.output_policy().to(torch.float64)
    panels = [{"reward": trainer.expert.r, "policy": trainer.expert.pi, "title": "expert (true reward)"}]
    for k, why in ((int(np.argmin(l1)), "best occupancy L1"), (int(np.argmin(dist)), "best reward distance")):
        if len(panels) == 2 and k == int(np.argmin(l1)):
            continue  # one run is best at both
        panels.append({"reward": R_all[k], "policy": pi_all[k],
                       "title": f"{trainer.name} run {k} ({why}: L1 {l1[k]:.3f}, r-dist {dist[k]:.2f})"})
    plot_comparison(world, panels, share_scale=False, path=out / "reward_policy.png")
    steps = np.asarray(h["iteration"])
    curves = {k: np.stack(h[k]).T for k in ("occupancy_l1", "occupancy_l1_empirical", "reward_distance", "epic",
                                             "reward_gap", "constraint_violation", "w_norm", "xi") if k in h}
    plot_curves(curves, steps=steps, path=out / "training_curves.png",
                log={"occupancy_l1": True, "occupancy_l1_empirical": True, "constraint_violation": False},
                title=f"{trainer.name}: mean ± std over {trainer.R} runs")



def print_summary(summary: dict[str, Any], out: Path, file=None) -> None:
    """The summary's figures, one line each, to ``file`` (default: the ``sys.stdout`` of the moment of the call, not
    of the import)."""
    file = sys.stdout if file is None else file

    def f(k):
        s = summary[k]
        return f"{s['mean']:.4g} ± {s['std']:.2g}"

    print(f"\n{summary['algorithm']} on {summary['world']}: {summary['runs']} runs x {summary['iterations']} iterations "
          f"({summary['stop_reason']})", file=file)
    for k in ("occupancy_l1_exact_expert", "occupancy_l1_empirical_expert", "epic", "reward_distance", "reward_gap",
              "constraint_violation", "best_response_occupancy_l1", "iterations_to_convergence_pm5",
              "expert_sample_error_l1"):
        if k not in summary:
            continue
        extra = ""
        if k == "reward_distance" and "reward_distance_zero_reward" in summary:
            extra = f"   (the all-zero reward: {summary['reward_distance_zero_reward']['value']:.4g}; " \
                    f"{summary['reward_distance']['measured_over']})"
        if k == "epic":
            extra = f"   (a random reward: {summary['epic']['random_reward']:.3g}; shaping-invariant)"
        print(f"  {k:32s} {f(k)}{extra}", file=file)
    for k in ("iterations_to_occupancy_l1", "iterations_to_epic", "iterations_to_reward_distance"):
        if k in summary:
            s = summary[k]
            mean = "never" if s["mean"] is None else f"{s['mean']:.4g}"
            print(f"  {k:32s} {mean} (target {s['target']:g}, {s['runs_reached']} of {summary['runs']} runs)",
                  file=file)
    cal = summary.get("expert_calibration")
    if cal is not None:
        on = [any(r) for r in cal["calibrated"]]
        lo = min(min(r) for r in cal["target_cost_over_b_before"])
        hi = max(max(r) for r in cal["target_cost_over_b_before"])
        print(f"  {'expert target calibrated to b':32s} {sum(on)} of {len(on)} runs (target {lo:.3g}-{hi:.3g} b "
              f"before; expert_calibration in summary.json)", file=file)
    t = summary["time_per_iteration_s"]
    print(f"  {'time per run-iteration':32s} {t['per_run'] * 1e3:.4f} ms", file=file)
    print(f"outputs in {out}", file=file)
