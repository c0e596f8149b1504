"""The typed config schema: every key of a training config, its type, its range and its default, once.

``recipes/configs/sgda_cirl.yaml`` lists these defaults commented out, with what each key means (a test keeps
the list equal to the schema); the named configs state only what they change. Classes the config builds read
their defaults from here (:func:`default`). :func:`validate` turns a merged mapping
into a complete, checked one, or raises a :class:`ConfigError` that names the key, what it must be,
and what was given. Nothing here imports torch: a bad config answers before any heavy work.

Per-run keys (:data:`PER_RUN_KEYS`: the step sizes ``optim.eta_q/eta_pi/eta_w/eta_xi``, ``optim.schedule_t0``,
``beta``, ``projection.radius``, ``collector.explore_eps``) take a number or a list: one value per run, or
``G`` values with ``G`` dividing ``runs`` (each for ``runs / G`` consecutive runs), so a sweep over them
rides along the run dimension ``R`` (``docs/sweeps.md``).

Free mappings (``loss.q_kwargs``, ``loss.constraint_q_kwargs``) take any keys; the piece they
configure checks them against its constructor when the trainer is built.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field
from typing import Any

__all__ = ["FREE_MAPPINGS", "PER_RUN_KEYS", "ConfigError", "TrainConfig", "defaults", "list_valued", "per_run_values",
           "validate"]


class ConfigError(ValueError):
    """A bad config key or value; the message names it and the fix."""


def _num(default, *, ge=None, gt=None, le=None, lt=None, integer=False, none=False, per_run=False, doc=""):
    return field(default=default, metadata={"kind": "int" if integer else "float", "ge": ge, "gt": gt,
                                            "le": le, "lt": lt, "none": none, "per_run": per_run, "doc": doc})


def _str(default, *, choices=None, none=False, doc=""):
    return field(default=default, metadata={"kind": "str", "choices": choices, "none": none, "doc": doc})


def _bool(default, doc=""):
    return field(default=default, metadata={"kind": "bool", "doc": doc})


def _strlist(default, *, choices=None, doc=""):
    return field(default_factory=lambda: list(default), metadata={"kind": "strlist", "choices": choices, "doc": doc})


def _mapping(doc=""):
    return field(default_factory=dict, metadata={"kind": "mapping", "doc": doc})


def _pair(default=None, *, integer=False, none=True, doc=""):
    return field(default=default, metadata={"kind": "pair", "integer": integer, "none": none, "doc": doc})


def _any(default=None, doc=""):
    return field(default=default, metadata={"kind": "any", "doc": doc})


def _section(cls):
    return field(default_factory=cls, metadata={"kind": "section"})


@dataclass
class Expert:
    beta: float = _num(0.1, gt=0, doc="expert's temperature (§4.1.1)")
    method: str = _str("dual_ascent", choices=("dual_ascent", "convex"))
    n_trajectories: int = _num(1000, ge=1, integer=True)
    horizon: int = _num(100, ge=1, integer=True)
    demos: str | None = _str(None, none=True, doc="a demonstrations file shared by all runs")
    seed: int = _num(1000, integer=True)
    target: str = _str("cloned", choices=("cloned", "empirical"))
    cloned_transitions: int = _num(2_000_000, ge=1, integer=True)
    calibrate: str = _str("budget", choices=("none", "budget"),
                          doc="budget: tilt the demonstrations so that the dual target costs b where they are within "
                              "calibrate_z standard errors of it (the expert's constraints bind; "
                              "model/calibration.py)")
    calibrate_z: float = _num(3.0, gt=0, doc="binding: demonstrations' cost within this many standard errors of b")
    calibrate_tol: float = _num(0.01, gt=0, lt=1, doc="stop the tilt when the target's cost is this close to b")
    handoff: float | None = _num(None, gt=0, lt=1, none=True, doc="continuous tracker: pass-through radius, cells")
    turn_threshold: float = _num(0.3, gt=0, doc="continuous tracker: heading error (rad) it turns on the spot above")
    batch: int = _num(0, ge=0, integer=True, doc="expert trajectories per run and iteration for losses that read "
                                                  "expert transitions; 0: all demonstrations, each weighted")


@dataclass
class Collector:
    kind: str = _str("tabular", choices=("tabular", "torchrl"))
    batch_size: int = _num(20, ge=1, integer=True)
    frames_per_batch: int | None = _num(10, ge=1, integer=True, none=True)
    max_steps: int = _num(100, ge=1, integer=True)
    minimal: bool = _bool(True)
    explore_batch: int = _num(4, ge=0, integer=True)
    explore_eps: float = _num(0.3, ge=0, le=1, per_run=True)
    write_reward: bool = _bool(False, doc="write r_w - xi^T psi into ('next', 'reward') of every batch")


@dataclass
class Reward:
    features: str = _str("states_unconstrained")


@dataclass
class Loss:
    q: str = _str("soft_td")
    policy: str = _str("npg")
    autograd: bool = _bool(False)
    q_normalise: str = _str("visits", choices=("batch", "visits"))
    q_init: float = _num(0.0)
    q_kwargs: dict = _mapping("extra options of the loss.q loss, passed to its constructor")
    constraint_q: str = _str("none", doc="the constraint critic Q_Psi (Q-CIRL): none | td")
    constraint_q_kwargs: dict = _mapping("extra options of the loss.constraint_q loss")


@dataclass
class Optim:
    eta_q: float = _num(0.6, gt=0, per_run=True)
    eta_pi: float = _num(0.5, gt=0, per_run=True)
    eta_w: float = _num(0.3, ge=0, per_run=True)
    eta_xi: float = _num(1.0, ge=0, per_run=True)
    eta_qc: float = _num(0.6, gt=0, doc="the constraint critic's step (Q-CIRL, eq. (2.31))")
    schedule: str = _str("inverse", choices=("constant", "inverse_sqrt", "inverse"))
    schedule_t0: float = _num(1000.0, gt=0, per_run=True)
    decay: list = _strlist(["eta_w", "eta_xi"], choices=("eta_w", "eta_xi", "eta_pi", "eta_q", "eta_qc"))
    weight_decay_w: float = _num(0.0, ge=0)


@dataclass
class Projection:
    kind: str = _str("l1_ball", choices=("l1_ball", "l2_ball", "linf_ball", "nonneg", "l1_ball_nonneg", "none"))
    radius: float = _num(2.0, gt=0, per_run=True)


@dataclass
class Dual:
    reward: str = _str("projected_gradient")
    constraint: str = _str("projected_gradient")
    reward_kwargs: dict = _mapping("options of the dual.reward step by name (e.g. alpha for iq_chi2, kp for pid)")
    constraint_kwargs: dict = _mapping("options of the dual.constraint step by name (e.g. kp, kd, xi_max for pid)")


@dataclass
class Hooks:
    eval_every: int = _num(500, ge=1, integer=True)
    log_every: int = _num(500, ge=1, integer=True)
    checkpoint_every: int = _num(50_000, ge=0, integer=True)
    tensorboard: bool = _bool(True)
    progress: bool = _bool(True)
    early_stop: bool = _bool(False)
    early_stop_metric: str = _str("occupancy_l1", doc="a metric the learner's evaluation records (core.metric_names; "
                                                      "checked against the learner's list)")
    early_stop_patience: int = _num(20, ge=2, integer=True)
    early_stop_tol: float = _num(0.0, ge=0)
    converge: bool = _bool(True, doc="stop when w and xi have stopped moving (hooks.ConvergenceHook)")
    converge_every: int = _num(500, ge=1, integer=True, doc="iterations between the rule's checks")
    converge_window: int = _num(5, ge=1, integer=True, doc="checks in a row that must show no move")
    converge_tol: float = _num(0.01, gt=0, doc="largest move per check, relative to the iterate's L1 norm")
    converge_min_iter: int = _num(0, ge=0, integer=True, doc="iterations before the rule may stop a run")
    converge_require: str | None = _str(None, none=True, doc="a metric of the latest evaluation that must also be "
                                                           "at most converge_require_max (e.g. constraint_violation)")
    converge_require_max: float = _num(0.0, ge=0, doc="the bound on converge_require")


@dataclass
class Env:
    """The continuous env of ``algorithm: sac`` (:class:`cirl_rl.continuous.unicycle.UnicycleParams`), and its envs per run."""

    dt: float = _num(0.1, gt=0, doc="seconds per step")
    v_max: float | None = _num(None, gt=0, none=True, doc="|v| bound, m/s; null: the Jetbot's wheel limit")
    omega_max: float = _num(3.0, gt=0, doc="|omega| bound, rad/s")
    noise_rel: float = _num(0.05, ge=0, doc="multiplicative actuation noise")
    noise_abs: float = _num(0.005, ge=0, doc="additive actuation noise")
    max_steps: int = _num(300, ge=1, integer=True, doc="episode truncation")
    gamma: float | None = _num(None, gt=0, lt=1, none=True, doc="per-step discount; null: world gamma per cell")
    solid: list = _strlist([], doc="constraint ids whose segments are walls too")
    start_jitter: float = _num(0.0, ge=0, le=0.5, doc="start offset from the cell centre, fraction of a cell")
    action_repeat: int = _num(1, ge=1, integer=True, doc="physics steps of dt per env step (the policy's rate)")
    room_walls: str = _str("stop", choices=("stop", "slide"), doc="the room's outer wall: stop (as the robot's "
                           "supervisor: the episode ends before it) | slide (along it)")
    stop_constraints: list = _strlist([], doc="constraint ids whose cells stop the robot as its supervisor does")
    stop_lookahead: float = _num(0.2, ge=0, doc="seconds of the supervisor's look-ahead (room_walls: stop)")
    stop_margin: float = _num(0.05, ge=0, doc="metres beyond the look-ahead's end (room_walls: stop)")
    shield: str | None = _str(None, choices=("all", "deploy"), none=True, doc="stop shield: all | deploy | null")
    explore_starts: float = _num(0.0, ge=0, le=1, doc="fraction of the training envs that start in any cell "
                                                      "(exploration; not counted by the estimator)")
    budget: str = _str("tracker", choices=("tracker", "cell_time"),
                       doc="the constraint thresholds in discounted seconds: tracker (b times the tracking expert's "
                           "seconds per tabular cell-step, continuous/budget.py) | cell_time (b * gridsize / v_max)")
    budget_episodes: int = _num(10_000, ge=2, integer=True, doc="tracker episodes that measure the tracker budget")
    budget_seconds: Any = _any(None, doc="explicit thresholds, discounted seconds per constraint; null: env.budget's "
                                         "rule (the SAC-CIRL recipe writes the derived ones here)")
    num_envs: int = _num(4, ge=1, integer=True, doc="training envs per run")
    eval_episodes: int = _num(32, ge=1, integer=True, doc="episodes per run of each evaluation")
    final_eval_episodes: int = _num(1000, ge=0, integer=True,
                                    doc="fresh episodes per run of the final evaluation that summary.json reports "
                                        "(0: the last periodic evaluation's)")


@dataclass
class SAC:
    """SAC-CIRL's networks and losses (``algorithm: sac``)."""

    reward: str = _str("cirl", choices=("cirl", "env"), doc="cirl: the learned Lagrangian reward; env: plain SAC")
    loss: str = _str("ensemble", doc="the SAC loss: ensemble (continuous/ensemble_loss.py) | torchrl (SACLoss)")
    normalise: bool = _bool(True, doc="map the networks' inputs to [-1, 1] by the room's and the action box's bounds")
    fourier: float = _num(0.0, ge=0, doc="Fourier basis of the position up to fourier x the grid's Nyquist; 0: off")
    cell_embedding: bool = _bool(False, doc="a learned row per grid cell in both networks' first layer")
    hidden: int = _num(128, ge=1, integer=True)
    depth: int = _num(2, ge=1, integer=True)
    lr_actor: float = _num(3e-4, gt=0)
    lr_q: float = _num(3e-4, gt=0)
    batch_size: int = _num(256, ge=1, integer=True, doc="transitions per run per update")
    buffer_size: int = _num(200_000, ge=1, integer=True, doc="replay capacity, transitions per run")
    frames_per_batch: int = _num(1, ge=1, integer=True, doc="steps per env per iteration")
    init_random_frames: int = _num(2000, ge=0, integer=True, doc="uniform random steps per run before learning")
    tau: float = _num(0.005, gt=0, le=1, doc="SoftUpdate of the target critics")
    alpha: float | None = _num(None, gt=0, none=True, doc="fixed entropy temperature; null: beta")
    window: int = _num(20, ge=1, integer=True, doc="episodes the feature/cost estimate averages (EMA)")
    mode_envs: int = _num(0, ge=0, integer=True, doc="training envs per run acting with the actor's mode (what the "
                                                    "robot runs); their episodes alone give the cost estimate")
    expert_fraction: float = _num(0.25, ge=0, lt=1, doc="share of each minibatch drawn from the demonstrations")
    select: str = _str("feasible", choices=("feasible", "last"),
                       doc="the iterate each run deploys: feasible (the evaluated one that meets the budget by "
                           "select_z standard errors and reaches an exit most often; the last if none does) | last")
    select_z: float = _num(1.0, ge=0, doc="sac.select: feasible's margin, in standard errors of the evaluated cost")


@dataclass
class Summary:
    target_occupancy_l1: float | None = _num(None, gt=0, none=True, doc="null: the thesis's final value")
    target_reward_distance: float | None = _num(None, gt=0, none=True, doc="null: the thesis's final value")
    target_epic: float = _num(0.05, gt=0, le=1, doc="the EPIC distance time-to-accuracy counts to")


@dataclass
class Output:
    dir: str | None = _str(None, none=True)
    figures: bool = _bool(True)


@dataclass
class TrainConfig:
    """The whole training config (``recipes/configs/sgda_cirl.yaml`` documents each key, commented out)."""

    config_name: str = _str("sgda_cirl")
    algorithm: str = _str("sgda", doc="the learner, by its registered name (cirl_rl.app.registry.LEARNERS)")
    plugins: list = _strlist([], doc="modules or .py files imported before the config is checked; they register "
                                     "learners, critics, steps (docs/extending.md)")
    world: str = _str("envs/gridworld_6x6.json")
    runs: int = _num(10, ge=1, integer=True)
    seed: int = _num(0, integer=True)
    max_iter: int = _num(200_000, ge=0, integer=True)
    beta: float = _num(0.1, gt=0, per_run=True)
    dtype: str = _str("float32", choices=("float32", "float64"))
    threads: int = _num(1, ge=1, integer=True)
    resume: str | None = _str(None, none=True)
    occupancy: str = _str("sampled", choices=("sampled", "exact"))
    average: float = _num(0.0005, ge=0, lt=1)
    average_follows_schedule: bool = _bool(True)
    average_power: float = _num(0.0, ge=0)
    expert: Expert = _section(Expert)
    collector: Collector = _section(Collector)
    reward: Reward = _section(Reward)
    loss: Loss = _section(Loss)
    optim: Optim = _section(Optim)
    projection: Projection = _section(Projection)
    dual: Dual = _section(Dual)
    hooks: Hooks = _section(Hooks)
    env: Env = _section(Env)
    sac: SAC = _section(SAC)
    summary: Summary = _section(Summary)
    output: Output = _section(Output)


def _sections(cls) -> dict[str, type]:
    return {f.name: f.default_factory for f in dataclasses.fields(cls) if f.metadata.get("kind") == "section"}


def defaults(cls=TrainConfig) -> dict[str, Any]:
    """The schema's defaults as a plain nested dict."""
    return dataclasses.asdict(cls())


def default(key: str) -> Any:
    """The schema's default of the dotted ``key`` (``"hooks.checkpoint_every"``): the one place each default is written;
    classes the config builds take their defaults from here."""
    return get_dotted(_DEFAULTS or _DEFAULTS.update(defaults()) or _DEFAULTS, key)


_DEFAULTS: dict[str, Any] = {}


def _free(cls=TrainConfig, prefix: str = "") -> set[str]:
    out = set()
    for f in dataclasses.fields(cls):
        kind = f.metadata.get("kind")
        if kind == "mapping":
            out.add(prefix + f.name)
        elif kind == "section":
            out |= _free(f.default_factory, prefix + f.name + ".")
    return out


#: dotted keys whose value is a free mapping (any keys; checked by the piece they configure)
FREE_MAPPINGS = frozenset(_free())


def _as_number(key: str, v: Any, meta: dict) -> Any:
    if isinstance(v, str):  # YAML 1.1 reads 1e-3 (no dot) as a string; take it as the number it means
        try:
            v = float(v)
        except ValueError:
            raise ConfigError(f"config key '{key}' expects a number, got {v!r}") from None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"config key '{key}' expects a number, got {v!r}")
    v = float(v) if isinstance(v, float) else int(v)
    if isinstance(v, float) and not math.isfinite(v):
        raise ConfigError(f"config key '{key}' must be a finite number, got {v!r}")
    if meta["kind"] == "int":
        if isinstance(v, float):
            if not v.is_integer():
                raise ConfigError(f"config key '{key}' must be an integer, got {v!r}")
            v = int(v)
    else:
        v = float(v)
    bounds = (("ge", lambda a, b: a >= b, ">="), ("gt", lambda a, b: a > b, ">"),
              ("le", lambda a, b: a <= b, "<="), ("lt", lambda a, b: a < b, "<"))
    for name, ok, sym in bounds:
        lim = meta.get(name)
        if lim is not None and not ok(v, lim):
            rng = " and ".join(f"{s} {meta[n]:g}" for n, _, s in bounds if meta.get(n) is not None)
            raise ConfigError(f"config key '{key}' must be {rng}, got {v:g}")
    return v


def _check_value(key: str, v: Any, meta: dict) -> Any:
    kind = meta["kind"]
    if kind == "any":       # checked by the entry point that reads it (e.g. transfer's checkpoints)
        return v
    if v is None:
        if meta.get("none"):
            return None
        raise ConfigError(f"config key '{key}' needs a value (null is not allowed here)")
    if kind in ("int", "float"):
        if meta.get("per_run") and isinstance(v, (list, tuple)):
            if not v:
                raise ConfigError(f"config key '{key}' got an empty list; give a number, or one number per run "
                                  f"(or per group of runs)")
            return [_as_number(f"{key}[{i}]", x, meta) for i, x in enumerate(v)]
        return _as_number(key, v, meta)
    if kind == "pair":      # two finite numbers: a cell (I, J) or a position (x, y) in metres
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            raise ConfigError(f"config key '{key}' expects two numbers, e.g. {key}=[7,8], got {v!r}")
        sub = {"kind": "int" if meta.get("integer") else "float"}
        return [_as_number(f"{key}[{i}]", x, sub) for i, x in enumerate(v)]
    if kind == "bool":
        if not isinstance(v, bool):
            raise ConfigError(f"config key '{key}' expects true/false, got {v!r}")
        return v
    if kind == "str":
        one_of = f" (one of {list(meta['choices'])})" if meta.get("choices") else ""
        if not isinstance(v, str):
            raise ConfigError(f"config key '{key}' expects a string{one_of}, got {v!r}")
        if not v.strip():
            raise ConfigError(f"config key '{key}' is empty; give a value{one_of}")
        choices = meta.get("choices")
        if choices and v not in choices:
            close = difflib.get_close_matches(v, list(choices), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"config key '{key}': unknown value {v!r}{hint} Choose one of {list(choices)}")
        return v
    if kind == "strlist":
        if isinstance(v, str):
            v = [v]
        if not isinstance(v, (list, tuple)) or not all(isinstance(x, str) for x in v):
            raise ConfigError(f"config key '{key}' expects a list of names, got {v!r}")
        bad = [x for x in v if meta.get("choices") and x not in meta["choices"]]
        if bad:
            raise ConfigError(f"config key '{key}': unknown name {bad[0]!r}; choose from {list(meta['choices'])}")
        return list(v)
    if kind == "mapping":
        if not isinstance(v, dict):
            raise ConfigError(f"config key '{key}' expects a mapping (e.g. {key}.alpha=0.5), got {v!r}")
        bad = [k for k in v if not isinstance(k, str)]
        if bad:
            raise ConfigError(f"config key '{key}': option names must be strings, got {bad[0]!r}")
        return dict(v)
    raise AssertionError(kind)  # pragma: no cover


def unknown_key(key: str, valid) -> ConfigError:
    """The error for an unknown ``key`` (dotted), with the near miss among ``valid`` names at its level."""
    parts = key.split(".")
    close = difflib.get_close_matches(parts[-1], sorted(valid), n=1)
    hint = f"; did you mean '{'.'.join(parts[:-1] + [close[0]])}'?" if close else ""
    return ConfigError(f"unknown config key '{key}'{hint} Valid keys here: {sorted(valid)}")


def validate(data: dict, cls=TrainConfig, prefix: str = "") -> dict[str, Any]:
    """A complete, checked copy of ``data`` (missing keys take the schema's defaults).

    Raises:
        ConfigError: an unknown key (with the near miss), a wrong type, a number that is not finite or
            out of its range, an integer key given a fraction, an unknown choice.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"config key '{prefix.rstrip('.') or '<top>'}' is a section; give a mapping of its keys")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in data:
        if k not in fields:
            raise unknown_key(prefix + str(k), fields)
    out: dict[str, Any] = {}
    for name, f in fields.items():
        key = prefix + name
        meta = f.metadata
        if meta.get("kind") == "section":
            sub = data.get(name, {})
            if not isinstance(sub, dict):
                raise ConfigError(f"config key '{key}' is a section ({sorted(_field_names(f.default_factory))}); "
                                  f"set one of its keys, e.g. {key}.{next(iter(_field_names(f.default_factory)))}=...")
            out[name] = validate(sub, f.default_factory, key + ".")
            continue
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        out[name] = _check_value(key, data[name], meta) if name in data else default
    if cls is TrainConfig:
        check_per_run_lengths(out)
    return out


def _per_run_fields(cls=TrainConfig, prefix: str = "") -> list[str]:
    out = []
    for f in dataclasses.fields(cls):
        if f.metadata.get("kind") == "section":
            out += _per_run_fields(f.default_factory, prefix + f.name + ".")
        elif f.metadata.get("per_run"):
            out.append(prefix + f.name)
    return out


#: dotted keys that accept one value per run (a list of length ``runs``, or of length ``G`` dividing ``runs``:
#: each value then holds for ``runs / G`` consecutive runs); the trainer holds them as ``[R]`` arrays
PER_RUN_KEYS = tuple(_per_run_fields())


def get_dotted(cfg: dict, key: str) -> Any:
    node = cfg
    for p in key.split("."):
        node = node[p]
    return node


def check_per_run_lengths(cfg: dict) -> None:
    """Each list-valued per-run key has ``runs`` values or a number of values that divides ``runs``."""
    R = int(cfg["runs"])
    for key in PER_RUN_KEYS:
        v = get_dotted(cfg, key)
        if isinstance(v, list) and R % len(v):
            raise ConfigError(f"config key '{key}' has {len(v)} values for runs={R}; give one number, {R} values "
                              f"(one per run) or G values with G dividing runs (each for runs/G consecutive runs)")


def per_run_values(value: Any, runs: int) -> Any:
    """A per-run key's value as the trainer holds it: a float for a scalar, else a float64 array ``[runs]``
    (a list of ``G`` values repeated ``runs / G`` times each, run ``r`` taking value ``r // (runs / G)``)."""
    if not isinstance(value, (list, tuple)):
        return float(value)
    import numpy as np

    v = np.asarray(value, dtype=np.float64)
    if runs % len(v):
        raise ConfigError(f"{len(v)} per-run values do not divide runs={runs}")
    return np.repeat(v, runs // len(v))


def list_valued(cfg: dict) -> list[str]:
    """The per-run keys of ``cfg`` given as lists."""
    return [k for k in PER_RUN_KEYS if isinstance(get_dotted(cfg, k), list)]


def _field_names(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def field_meta(key: str) -> dict | None:
    """The schema metadata of a dotted key (``None`` if it is not a leaf of the schema)."""
    cls = TrainConfig
    parts = key.split(".")
    for i, p in enumerate(parts):
        fs = {f.name: f for f in dataclasses.fields(cls)}
        if p not in fs:
            return None
        f = fs[p]
        if f.metadata.get("kind") == "section":
            cls = f.default_factory
            continue
        return dict(f.metadata) if i == len(parts) - 1 else None
    return None
