"""The plan of a sweep (:mod:`cirl_rl.app.sweep`): its settings (the grid's product times the random draws),
which swept keys ride along the run dimension ``R`` and which make separate trials, and each trial's config.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.config import Config, ConfigError, load_config
from ..core.schema import PER_RUN_KEYS, field_meta
from .sweep_spec import SweepSpec

__all__ = ["Trial", "plan", "settings", "trial_config"]


def _log_scale(key: str) -> bool:
    leaf = key.rsplit(".", 1)[-1]
    return leaf.startswith("eta_") or leaf in ("schedule_t0", "beta")


def _random_points(spec: SweepSpec) -> list[dict]:
    if not spec.random:
        return [{}]
    rng = np.random.default_rng(spec.sweep_seed)
    points = []
    for _ in range(spec.samples):
        p = {}
        for key, rng_spec in spec.random.items():
            nums = [x for x in rng_spec[:2] if isinstance(x, (int, float)) and not isinstance(x, bool)]
            if len(nums) == 2 and len(rng_spec) <= 3:
                lo, hi = float(nums[0]), float(nums[1])
                how = rng_spec[2] if len(rng_spec) == 3 else ("log" if _log_scale(key) else "uniform")
                if how not in ("log", "uniform"):
                    raise ConfigError(f"sweep argument 'random.{key}': the third entry is log or uniform, got {how!r}")
                if how == "log" and not (0 < lo <= hi):
                    raise ConfigError(f"sweep argument 'random.{key}': a log-uniform range needs 0 < lo <= hi")
                x = math.exp(rng.uniform(math.log(lo), math.log(hi))) if how == "log" else rng.uniform(lo, hi)
                meta = field_meta(key) or {}
                p[key] = int(round(x)) if meta.get("kind") == "int" else float(f"{x:.6g}")
            else:
                p[key] = rng_spec[int(rng.integers(len(rng_spec)))]
        points.append(p)
    return points


def settings(spec: SweepSpec) -> list[dict]:
    """Every setting of the sweep: the grid's product, times the random samples (``sweep_seed``)."""
    keys = list(spec.grid)
    grid = [dict(zip(keys, vals)) for vals in itertools.product(*(spec.grid[k] for k in keys))] or [{}]
    return [{**g, **r} for g in grid for r in _random_points(spec)]


@dataclass
class Trial:
    """One process's worth of the sweep: the values of the keys that cannot ride along R, and the settings of the
    keys that do (one per group of ``seeds`` runs)."""

    id: str
    fixed: dict[str, Any]
    along: list[dict[str, Any]]
    overrides: list[str]

    def runs_of(self, g: int, seeds: int) -> slice:
        return slice(g * seeds, (g + 1) * seeds)


def _ov(key: str, value: Any) -> str:
    return f"{key}={json.dumps(value)}"


def _base_name(spec: SweepSpec) -> str:
    return "q_cirl" if spec.base.startswith("q_cirl") else ("gda_cirl" if spec.base.startswith("gda") else "sgda_cirl")


def trial_config(spec: SweepSpec, overrides: list[str]) -> Config:
    """The resolved config of a trial (``config=<base>`` + the fixed overrides + the trial's own)."""
    return load_config(_base_name(spec), [f"config={spec.base}", *spec.fixed, *overrides])


def _along_keys(spec: SweepSpec, swept: list[str]) -> list[str]:
    """The swept keys that ride along R for this base (the learner holds them as ``[R]`` arrays)."""
    if not spec.along_r:
        return []
    along = [k for k in swept if k in PER_RUN_KEYS]
    if not along:
        return along
    from .registry import check_config

    while along:  # keys the learner refuses as lists (e.g. Q-CIRL's beta) become trial keys
        cfg = trial_config(spec, [_ov(k, [spec.grid.get(k, spec.random.get(k))[0]] * 2) for k in along] + ["runs=2"])
        try:
            check_config(cfg)
            return along
        except ConfigError as e:
            bad = [k for k in along if f"'{k}'" in str(e)]
            if not bad:
                raise
            along.remove(bad[0])
    return along


def plan(spec: SweepSpec) -> tuple[list[Trial], list[str], list[str]]:
    """``(trials, along_keys, trial_keys)``: the settings grouped into trials by the keys that cannot ride along R."""
    pts = settings(spec)
    swept = list(spec.grid) + list(spec.random)
    along = _along_keys(spec, swept)
    outer = [k for k in swept if k not in along]
    groups: dict[str, tuple[dict, list[dict]]] = {}
    for p in pts:
        fixed = {k: p[k] for k in outer}
        groups.setdefault(json.dumps(fixed, sort_keys=True), (fixed, []))[1].append({k: p[k] for k in along})
    trials = []
    for i, (fixed, al) in enumerate(groups.values()):
        ov = [_ov(k, v) for k, v in fixed.items()]
        if along:
            ov += [_ov(k, [s[k] for s in al]) for k in along]
        ov.append(f"runs={len(al) * spec.seeds}")
        trial_config(spec, ov)  # every trial's config is checked before anything runs
        trials.append(Trial(id=f"t{i:03d}", fixed=fixed, along=al, overrides=ov))
    return trials, along, outer
