"""What a tabular training run will cost in memory, estimated from its sizes before anything is allocated.

:func:`check_cost` runs in every training recipe's pre-check (:func:`cirl_rl.app.experiment.check_training_inputs`),
after the config and the world are read and before torch is imported. It sums the large allocations a run
makes, by the config key that sizes each:

* the world's transition law ``P[S, A, S]`` (float64, its working copies: the world's own check, repeated here
  so that the total is right);
* the exact evaluation's per-run systems ``(I - gamma P_pi)`` and their factors, ``runs x S x S`` float64;
* the demonstrations, ``runs x expert.n_trajectories x expert.horizon`` steps of about 120 bytes;
* the collector's batches, ``runs x (collector.batch_size + collector.explore_batch) x frames`` steps;
* the per-run tables (Q, Q_Psi, the policy, their averages, the feature tables), ``runs x S x A`` x 24 floats.

A run whose estimate exceeds the memory available (:func:`cirl_rl.model.world.memory_budget`, or
``CIRL_RL_MAX_MEMORY``) is refused in one line that names the key of the largest term and the largest value of
it that would fit, the others unchanged. The estimate is deliberately on the high side of what was measured
(``docs/results.md``); it is a guard against a run that would grow for minutes and then die, not a profiler.
"""

from __future__ import annotations

from typing import Any

from ..core.schema import ConfigError
from .world import World, memory_budget

__all__ = ["check_cost", "estimate_memory"]

#: bytes per sampled step in a demonstrations or collector TensorDict (17 entries, most 8 bytes)
STEP_BYTES = 120
#: float64 tables of size runs x S x A a tabular learner holds
TABLES = 24
#: working copies of P[S, A, S] (the world's check, cirl_rl.model.world._P_COPIES)
P_COPIES = 3


def _frames(cfg: Any) -> int:
    c = cfg["collector"]
    return int(c["max_steps"] if c.get("frames_per_batch") is None else c["frames_per_batch"])


def estimate_memory(cfg: Any, world: World) -> dict[str, float]:
    """Bytes by the config key (or keys) that size each term (see the module docstring)."""
    R, S, A = int(cfg["runs"]), world.n_states, world.n_actions
    e, c = cfg["expert"], cfg["collector"]
    return {
        "world (dimensions, gridsize)": P_COPIES * 8.0 * S * A * S,
        "runs (exact evaluation, runs x S x S)": 2 * 8.0 * R * S * S,
        "expert.n_trajectories x expert.horizon": STEP_BYTES * float(R) * int(e["n_trajectories"]) * int(e["horizon"]),
        "collector.batch_size": STEP_BYTES * float(R) * (int(c["batch_size"]) + int(c["explore_batch"])) * _frames(cfg),
        "runs (tables, runs x S x A)": TABLES * 8.0 * R * S * A,
    }


#: bytes of one replay-buffer transition of SAC-CIRL (observation, next observation, action, reward, flags, and
#: TorchRL's storage of the nested keys), on the high side
TRANSITION_BYTES = 256
#: float32 copies of each network's weights SAC holds (actor, two critics, their targets, Adam's two moments)
NET_COPIES = 12


def estimate_memory_sac(cfg: Any, world: World | None = None) -> dict[str, float]:
    """SAC-CIRL's large allocations: the replay buffers and the networks, by the key that sizes each."""
    R, sac = int(cfg["runs"]), cfg["sac"]
    hidden, depth = int(sac["hidden"]), int(sac["depth"])
    return {"sac.buffer_size": TRANSITION_BYTES * float(R) * int(sac["buffer_size"]),
            "sac.hidden": 4.0 * NET_COPIES * R * max(depth, 1) * hidden * hidden,
            "sac.batch_size": 4.0 * 64 * R * int(sac["batch_size"]) * max(hidden, 1)}


def _with(cfg: Any, dotted: str, value: int) -> dict:
    """A copy of ``cfg`` (deep enough) with the dotted key set to ``value``."""
    out = dict(cfg)
    parts = dotted.split(".")
    node = out
    for p in parts[:-1]:
        node[p] = dict(node[p])
        node = node[p]
    node[parts[-1]] = value
    return out


def _largest_fit(estimate, cfg: Any, key: str, budget: float) -> int:
    """The largest value of ``key`` (at most its current one) with which ``estimate`` fits in ``budget``, the other
    keys unchanged (0: none does). Bisection: every estimate grows with every size."""
    node = cfg
    for p in key.split("."):
        node = node[p]
    lo, hi = 0, int(node)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if sum(estimate(_with(cfg, key, mid)).values()) <= budget:
            lo = mid
        else:
            hi = mid - 1
    return lo


def _refuse(terms: dict[str, float], budget: float, label: str, fits: list[tuple[str, int]]) -> ConfigError:
    gib = 2.0 ** 30
    fits = [(k, v) for k, v in fits if v >= 1]
    advice = ("; with the rest unchanged, at most " + " or ".join(f"{k}={v}" for k, v in fits) + " fits") if fits \
        else "; shrink the world (dimensions, gridsize) or lower runs"
    top = sorted(terms.items(), key=lambda kv: -kv[1])[:3]
    return ConfigError(f"{label}: the run needs about {sum(terms.values()) / gib:.3g} GiB "
                       f"({', '.join(f'{k}: {v / gib:.3g} GiB' for k, v in top)}), more than the {budget / gib:.3g} "
                       f"GiB of memory available{advice}")


#: per largest term, the keys whose lower value would shrink it
_REMEDIES = {"expert": ("expert.n_trajectories", "expert.horizon"), "collector": ("collector.batch_size",),
             "runs": (), "world": (), "sac.buffer_size": ("sac.buffer_size",), "sac.hidden": ("sac.hidden",),
             "sac.batch_size": ("sac.batch_size",)}


def check_cost(cfg: Any, world: World, estimate_fn=None) -> dict[str, float]:
    """Refuse a run that cannot fit in memory, naming the key and the largest value that fits; returns the
    estimate otherwise. ``estimate_fn(cfg, world) -> {term: bytes}`` is the learner's estimate (its registry entry's
    ``memory``; default: the tabular learners')."""
    fn = estimate_fn or estimate_memory

    def estimate(c):
        return fn(c, world)

    terms, budget = estimate(cfg), float(memory_budget())
    if sum(terms.values()) <= budget:
        return terms
    term = max(terms, key=terms.get)
    keys = _REMEDIES.get(term, _REMEDIES.get(term.split(" ")[0].split(".")[0], ()))
    keys = list(keys) + (["runs"] if int(cfg["runs"]) > 1 else [])
    label = ("config keys 'expert.n_trajectories' and 'expert.horizon'" if term.startswith("expert")
             else f"config key '{term.split(' ')[0]}'")
    raise _refuse(terms, budget, label, [(k, _largest_fit(estimate, cfg, k, budget)) for k in keys])
