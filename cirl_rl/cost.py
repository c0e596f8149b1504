"""What a tabular training run will cost in memory, estimated from its sizes before anything is allocated.

:func:`check_cost` runs in every training recipe's pre-check (:func:`cirl_rl.experiment.check_training_inputs`),
after the config and the world are read and before torch is imported. It sums the large allocations a run
makes, by the config key that sizes each:

* the world's transition law ``P[S, A, S]`` (float64, its working copies: the world's own check, repeated here
  so that the total is right);
* the exact evaluation's per-run systems ``(I - gamma P_pi)`` and their factors, ``runs x S x S`` float64;
* the demonstrations, ``runs x expert.n_trajectories x expert.horizon`` steps of about 120 bytes;
* the collector's batches, ``runs x (collector.batch_size + collector.explore_batch) x frames`` steps;
* the per-run tables (Q, Q_Psi, the policy, their averages, the feature tables), ``runs x S x A`` x 24 floats.

A run whose estimate exceeds the memory available (:func:`cirl_rl.world.memory_budget`, or
``CIRL_RL_MAX_MEMORY``) is refused in one line that names the key of the largest term and the largest value of
it that would fit, the others unchanged. The estimate is deliberately on the high side of what was measured
(``docs/results.md``); it is a guard against a run that would grow for minutes and then die, not a profiler.
"""

from __future__ import annotations

from typing import Any

from .schema import ConfigError
from .world import World, memory_budget

__all__ = ["check_cost", "estimate_memory"]

#: bytes per sampled step in a demonstrations or collector TensorDict (17 entries, most 8 bytes)
STEP_BYTES = 120
#: float64 tables of size runs x S x A a tabular learner holds
TABLES = 24
#: working copies of P[S, A, S] (the world's check, cirl_rl.world._P_COPIES)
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


def _fits(cfg: Any, world: World, term: str, budget: float, terms: dict[str, float]) -> list[tuple[str, int]]:
    """Keys that would bring the run within ``budget``, each with its largest value, the others unchanged."""
    R = int(cfg["runs"])
    e, c = cfg["expert"], cfg["collector"]
    room = budget - sum(v for k, v in terms.items() if k != term)
    out = []
    if term.startswith("expert") and room > 0:
        out.append(("expert.n_trajectories", int(room // (STEP_BYTES * float(R) * int(e["horizon"])))))
        out.append(("expert.horizon", int(room // (STEP_BYTES * float(R) * int(e["n_trajectories"])))))
    if term.startswith("collector") and room > 0:
        out.append(("collector.batch_size", int(room // (STEP_BYTES * float(R) * _frames(cfg))) - int(c["explore_batch"])))
    per_run = sum(v for k, v in terms.items() if not k.startswith("world")) / max(R, 1)
    if R > 1 and per_run:
        out.append(("runs", int((budget - terms["world (dimensions, gridsize)"]) // per_run)))
    return [(k, v) for k, v in out if v >= 1]


#: bytes of one replay-buffer transition of SAC-CIRL (observation, next observation, action, reward, flags, and
#: TorchRL's storage of the nested keys), on the high side
TRANSITION_BYTES = 256
#: float32 copies of each network's weights SAC holds (actor, two critics, their targets, Adam's two moments)
NET_COPIES = 12


def estimate_memory_sac(cfg: Any) -> dict[str, float]:
    """SAC-CIRL's large allocations: the replay buffers and the networks, by the key that sizes each."""
    R, sac = int(cfg["runs"]), cfg["sac"]
    hidden, depth = int(sac["hidden"]), int(sac["depth"])
    return {"sac.buffer_size": TRANSITION_BYTES * float(R) * int(sac["buffer_size"]),
            "sac.hidden": 4.0 * NET_COPIES * R * max(depth, 1) * hidden * hidden,
            "sac.batch_size": 4.0 * 64 * R * int(sac["batch_size"]) * max(hidden, 1)}


def _with(cfg: Any, section: str, key: str, value: int) -> dict:
    """A shallow copy of ``cfg`` with ``cfg[section][key] = value``."""
    out = dict(cfg)
    out[section] = {**dict(cfg[section]), key: value}
    return out


def _bisect(ok, hi: int) -> int:
    """The largest ``v`` in ``[0, hi]`` with ``ok(v)`` (``ok`` monotone, ``ok(0)`` assumed)."""
    lo = 0
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if ok(mid):
            lo = mid
        else:
            hi = mid - 1
    return lo


def check_cost(cfg: Any, world: World) -> dict[str, float]:
    """Refuse a run that cannot fit in memory, naming the key and the largest value that fits; returns the
    estimate otherwise."""
    if cfg.get("algorithm") == "sac":
        terms = estimate_memory_sac(cfg)
        need, budget = sum(terms.values()), float(memory_budget())
        if need > budget:
            key = max(terms, key=terms.get)
            field_name = key.split(".")[1]
            fit = _bisect(lambda v: sum(estimate_memory_sac(_with(cfg, "sac", field_name, v)).values()) <= budget,
                          int(cfg["sac"][field_name]))
            raise ConfigError(f"config key '{key}': the run needs about {need / 2 ** 30:.3g} GiB (replay buffers "
                              f"{terms['sac.buffer_size'] / 2 ** 30:.3g} GiB, networks {terms['sac.hidden'] / 2 ** 30:.3g}"
                              f" GiB), more than the {budget / 2 ** 30:.3g} GiB of memory available"
                              + (f"; at most {key}={fit} fits with the rest unchanged" if fit >= 1 else
                                 "; lower runs"))
        return terms
    terms = estimate_memory(cfg, world)
    need, budget = sum(terms.values()), float(memory_budget())
    if need <= budget:
        return terms
    term = max(terms, key=terms.get)
    fits = _fits(cfg, world, term, budget, terms)
    gib = 2.0 ** 30
    advice = ("; with the rest unchanged, at most " + " or ".join(f"{k}={v}" for k, v in fits) + " fits") if fits \
        else "; shrink the world (dimensions, gridsize) or lower runs"
    top = sorted(terms.items(), key=lambda kv: -kv[1])[:3]
    label = ("config keys 'expert.n_trajectories' and 'expert.horizon'" if term.startswith("expert")
             else f"config key '{term.split(' ')[0]}'")
    raise ConfigError(f"{label}: the run needs about {need / gib:.3g} GiB "
                      f"({', '.join(f'{k}: {v / gib:.3g} GiB' for k, v in top)}), more than the {budget / gib:.3g} "
                      f"GiB of memory available{advice}")
