"""What a sweep was asked (:mod:`cirl_rl.app.sweep`): the arguments of ``recipes/sweep.py`` parsed and checked
into a :class:`SweepSpec` (the base config and its fixed overrides, the swept keys, the options), and the
summary metrics a sweep can rank by (:data:`METRICS`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import yaml

from ..core.config import ConfigError, load_config
from ..core.schema import field_meta

__all__ = ["METRICS", "SweepSpec", "parse_args"]

#: the summary.json metrics reported per setting (the first is the default ``metric``)
METRICS = ("occupancy_l1_exact_expert", "reward_distance", "constraint_violation", "best_response_occupancy_l1",
           "occupancy_l1_empirical_expert", "reward_gap")

_OPTIONS = {"base": str, "seeds": int, "samples": int, "sweep_seed": int, "metric": str, "mode": str, "out": str,
            "resume": str, "engine": str, "ray.address": str, "ray.num_cpus": int, "ray.cpus_per_trial": float,
            "asha": bool, "asha.grace": int, "report_every": int, "confirm": bool, "along_r": bool}


@dataclass
class SweepSpec:
    """What ``recipes/sweep.py`` was asked: the base config and its fixed overrides, the swept keys, the options."""

    base: str = "sgda_cirl"
    fixed: list[str] = field(default_factory=list)
    grid: dict[str, list] = field(default_factory=dict)
    random: dict[str, list] = field(default_factory=dict)
    seeds: int = 5
    samples: int = 0
    sweep_seed: int = 0
    metric: str = METRICS[0]
    mode: str = "min"
    out: str | None = None
    resume: str | None = None
    engine: str = "auto"
    ray: dict[str, Any] = field(default_factory=lambda: {"address": None, "num_cpus": None, "cpus_per_trial": 1.0})
    asha: bool = False
    asha_grace: int = 0
    report_every: int = 0
    confirm: bool = True
    along_r: bool = True

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d.pop("resume")
        return d


#: the sweep options' ranges (beside their types in _OPTIONS): (lower bound, inclusive)
_RANGES = {"seeds": 1, "samples": 1, "sweep_seed": 0, "ray.num_cpus": 1, "asha.grace": 1, "report_every": 1}


def _option_value(arg: str, k: str, val):
    """A sweep option's value, checked as the training schema checks a key: its type (an int option refuses a
    fraction, every number must be finite) and its range."""
    import math

    typ = _OPTIONS[k]
    if typ is bool:
        if not isinstance(val, bool):
            raise ConfigError(f"sweep argument '{arg}': {k} expects true/false")
        return val
    if val is None:
        if k in ("out", "resume", "ray.address"):
            return None
        raise ConfigError(f"sweep argument '{arg}': {k} needs a value")
    if typ is str:
        if not isinstance(val, (str, int, float)) or isinstance(val, bool) or not str(val).strip():
            raise ConfigError(f"sweep argument '{arg}': {k} expects a name or a path, got {val!r}")
        return str(val)
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
        raise ConfigError(f"sweep argument '{arg}': {k} expects a finite number, got {val!r}")
    if typ is int:
        if not float(val).is_integer():
            raise ConfigError(f"sweep argument '{arg}': {k} expects a whole number, got {val!r}")
        val = int(val)
        if k in _RANGES and val < _RANGES[k]:
            raise ConfigError(f"sweep argument '{arg}': {k} must be >= {_RANGES[k]}, got {val}")
        return val
    val = float(val)
    if not val > 0:
        raise ConfigError(f"sweep argument '{arg}': {k} must be > 0, got {val:g}")
    return val


def parse_args(argv: list[str]) -> SweepSpec:
    """``grid.<key>=[v1,v2,...]``, ``random.<key>=[lo,hi]`` (or ``[lo,hi,log|uniform]``, or a list of choices for a
    non-numeric key), the options of :class:`SweepSpec` (``seeds=5``, ``samples=20``, ``metric=...``, ``mode=min``,
    ``out=...``, ``resume=<out>``, ``engine=auto|ray|serial``, ``ray.address=auto``, ``ray.num_cpus=2``, ``asha=true``,
    ``confirm=false``, ``along_r=false``), and any other ``key=value``: an override of the base config."""
    from ..core.config import check_no_repeats

    spec = SweepSpec()
    check_no_repeats(argv)
    keys = [a.split("=", 1)[0].strip() for a in argv if "=" in a]
    if "out" in keys and "output.dir" in keys:
        raise ConfigError("sweep arguments 'out' and 'output.dir' name the same folder; give one of them")
    samples_given = False
    for arg in argv:
        if "=" not in arg:
            raise ConfigError(f"sweep argument '{arg}': expected key=value, e.g. grid.optim.eta_w=[0.1,0.3] or seeds=5")
        k, v = arg.split("=", 1)
        k = k.strip()
        if k == "output.dir":          # the other recipes' name for the output folder: the sweep's out=
            k = "out"
        try:
            val = yaml.safe_load(v) if v != "" else None
        except yaml.YAMLError:
            val = v
        if k.startswith(("grid.", "random.")):
            kind, key = k.split(".", 1)
            if not isinstance(val, list) or not val:
                raise ConfigError(f"sweep argument '{arg}': {kind}.{key} takes a list, e.g. {kind}.{key}=[0.1,0.3]")
            if key in spec.grid or key in spec.random:
                raise ConfigError(f"sweep argument '{arg}': {key} is swept twice")
            if field_meta(key) is None:
                load_config("sgda_cirl", [f"{key}={json.dumps(val[0])}"])  # raises the unknown-key error
            (spec.grid if kind == "grid" else spec.random)[key] = val
        elif k in _OPTIONS:
            val = _option_value(arg, k, val)
            samples_given |= k == "samples"
            if k.startswith("ray."):
                spec.ray[k[4:]] = val
            elif k == "asha.grace":
                spec.asha_grace = val
            else:
                setattr(spec, k, val)
        else:
            spec.fixed.append(arg)
    if spec.seeds < 1:
        raise ConfigError(f"sweep option 'seeds' must be >= 1, got {spec.seeds}")
    if spec.mode not in ("min", "max"):
        raise ConfigError(f"sweep option 'mode' must be min or max, got {spec.mode!r}")
    if spec.metric not in METRICS:
        raise ConfigError(f"sweep option 'metric': unknown {spec.metric!r}; choose one of {list(METRICS)}")
    if spec.engine not in ("auto", "ray", "serial"):
        raise ConfigError(f"sweep option 'engine' must be auto, ray or serial, got {spec.engine!r}")
    if spec.random and not samples_given:
        spec.samples = 10
    if samples_given and not spec.random:
        raise ConfigError("sweep option 'samples' counts random.<key> draws, but no key is drawn; add "
                          "random.<key>=[lo,hi] or drop samples")
    if not spec.grid and not spec.random and spec.resume is None:
        raise ConfigError("a sweep needs at least one swept key: grid.<key>=[...] or random.<key>=[lo,hi]")
    return spec
