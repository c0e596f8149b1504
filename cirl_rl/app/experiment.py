"""What every recipe does around the trainer: the expert, its demonstrations, the output folder,
``summary.json`` and the figures. Kept here so that recipes read top to bottom in one screen."""

from __future__ import annotations

import datetime as _dt
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.config import Config, ConfigError, load_config
from ..core.io import InputError, atomic_write_json, atomic_write_text, check_output_dir, read_bytes, torch_load
from ..model.world import World, WorldError, load_world

if TYPE_CHECKING:
    from tensordict import TensorDict

    from ..core.trainer import CIRLTrainer, ExpertInfo
    from ..model.cmdp import TabularCMDP


class _Lazy:
    """A module imported on first use. torch, tensordict, cvxpy and the trainer take seconds to import;
    a recipe checks its config and world (:func:`run_cli`) before any of them loads."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr):
        import importlib

        return getattr(importlib.import_module(self._name, __package__), attr)


torch = _Lazy("torch")
constrained = _Lazy("..model.constrained")
exact = _Lazy("..model.exact")


def pm5_convergence(*args, **kwargs):
    """:func:`cirl_rl.core.hooks.pm5_convergence` (imported on first use)."""
    from ..core.hooks import pm5_convergence as f

    return f(*args, **kwargs)


def first_episode_mask(td):
    """:func:`cirl_rl.model.estimation.first_episode_mask` (imported on first use)."""
    from ..model.estimation import first_episode_mask as f

    return f(td)


def user_errors() -> tuple[type[BaseException], ...]:
    """Errors that bad input causes, which a recipe reports as one line with exit status 2, no traceback.

    Every input error of the package is a ``ValueError`` naming the file or key, the field and the fix
    (:class:`~cirl_rl.core.io.InputError`, ``ConfigError``, ``WorldError``, ``CMDPError``,
    ``DemoWorldMismatchError``, ``ProjectionError``, ``ConstraintInfeasibleError``); ``UnicodeDecodeError``
    is one too. ``OSError`` (a path that cannot be read or written) and ``MemoryError`` are input
    problems at a recipe's level as well. Set ``CIRL_RL_DEBUG=1`` to get the traceback instead.
    """
    return (ValueError, OSError, MemoryError)


def _one_line(e: BaseException) -> str:
    """The message of ``e`` as one line, for ``error: ...``."""
    if isinstance(e, MemoryError) or "can't allocate memory" in str(e) or "out of memory" in str(e).lower():
        return ("out of memory: the world or the config asks for more than this machine holds; shrink the world "
                "(field 'dimensions', or a larger 'gridsize'), or lower runs, expert.n_trajectories, "
                "collector.batch_size")
    if isinstance(e, OSError) and not isinstance(e, InputError):
        if e.filename is None and e.strerror is None:      # OSError(msg), ConnectionError(msg): its own words
            msg = " ".join(str(e).split())
            return f"{type(e).__name__}: {msg}" if msg else type(e).__name__
        where = e.filename or "a file"
        return f"{where}: {e.strerror or type(e).__name__}; check the path and its permissions"
    msg = " ".join(str(e).split())
    return msg or type(e).__name__


def _flag(argv: list[str], name: str, env: str) -> tuple[list[str], bool]:
    """``argv`` without ``--<name>`` (or ``<name>=true``), and whether it was there (or the variable ``env`` is 1)."""
    flags = {f"--{name}", f"{name}=true", f"{name}=1"}
    rest = [a for a in argv if a not in flags]
    return rest, len(rest) != len(argv) or os.environ.get(env) == "1"


def run_cli(main, argv, check=None) -> None:
    """The one error boundary of every entry point: run ``check(argv)`` then ``main(argv)``.

    * Bad input (:func:`user_errors`: every input error of the package names the file or key) exits with
      status 2 and one line ``error: ...`` on stderr.
    * Anything else is a bug of cirl-rl, not of the input: one line ``error: internal error ...`` naming the
      exception, with a pointer to ``--debug``, and exit status 1. No traceback either way.
    * ``--debug`` (anywhere in ``argv``; or ``CIRL_RL_DEBUG=1``) lets the exception through, traceback and all.
    * ``--check`` (or ``CIRL_RL_CHECK=1``) runs ``check`` alone: the inputs are read and checked, nothing runs and
      nothing is written; exit 0 and ``inputs ok`` when they pass.

    ``check(argv)``, if given, runs first: the recipe's light checks of its config, its world and the files
    they name (:func:`check_training_inputs`), before main imports torch and starts the work, so a bad input
    answers in a fraction of a second and nothing is written. A ``main`` that returns an ``int`` exits with it.
    """
    argv, debug = _flag(list(argv), "debug", "CIRL_RL_DEBUG")
    argv, check_only = _flag(argv, "check", "CIRL_RL_CHECK")
    before = os.environ.get("CIRL_RL_CHECK")
    try:
        if check_only:           # the checks may go deeper (the pieces' options need torch): nothing runs after
            os.environ["CIRL_RL_CHECK"] = "1"
        if check is not None:
            check(argv)
        if check_only:
            if check is None:
                raise ConfigError("--check: this entry point has no separate input check; run it without --check")
            print("inputs ok")
            return
        code = main(argv)
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # noqa: BLE001 - the boundary: every exception ends in one line
        if debug:
            raise
        memory = isinstance(e, RuntimeError) and ("can't allocate memory" in str(e) or "out of memory" in str(e))
        if isinstance(e, user_errors()) or memory:
            print(f"error: {_one_line(e)}", file=sys.stderr)
            raise SystemExit(2) from None
        msg = " ".join(str(e).split())[:300]
        print(f"error: internal error, a bug in cirl-rl rather than in the input: {type(e).__name__}"
              f"{': ' + msg if msg else ''}; rerun with --debug for the traceback, and please report it",
              file=sys.stderr)
        raise SystemExit(1) from None
    finally:
        if before is None:
            os.environ.pop("CIRL_RL_CHECK", None)
        else:
            os.environ["CIRL_RL_CHECK"] = before
    if isinstance(code, int) and not isinstance(code, bool) and code:
        raise SystemExit(code)


def announce(cfg: Config) -> None:
    """The run's first line, before the heavy imports and the set-up (torch, the LP check, the expert, the
    demonstrations take seconds on a cold cache): what runs, on what, for how long at most."""
    print(f"{cfg.get('config_name') or 'run'}: {int(cfg.runs)} runs, at most {int(cfg.max_iter)} iterations, world "
          f"{cfg.world}; setting up ...", flush=True)


def _get(cfg: dict, dotted: str) -> Any:
    node: Any = cfg
    for p in dotted.split("."):
        if not isinstance(node, dict) or p not in node:
            return None
        node = node[p]
    return node


def input_file(cfg: dict, key: str, what: str) -> Path | None:
    """The file named by config ``key`` (``None`` if unset), checked to be a readable, non-empty regular file;
    else an :class:`~cirl_rl.core.io.InputError` naming the key."""
    value = _get(cfg, key)
    if value is None or value == "":
        return None
    if not isinstance(value, (str, Path)):
        raise InputError(f"config key '{key}': expected a path to a {what}, got {value!r}")
    path = Path(value).expanduser()
    try:
        if key == "expert.demos" and (path / "metadata.yaml").is_file():  # a ROS 2 bag is a folder (bag_demos)
            return path
        if not path.is_file():
            read_bytes(path, what)  # raises the reason: missing, a directory, not a regular file, unreadable
        if path.stat().st_size == 0:
            raise InputError(f"{path}: is empty (0 bytes), not a {what}; it was not written completely, "
                             f"regenerate it")
    except OSError as e:
        raise InputError(f"config key '{key}': {path}: cannot be read ({e.strerror}); check the path") from None
    except InputError as e:
        raise InputError(f"config key '{key}': {e}") from None
    return path


def world_of(cfg: dict, key: str = "world") -> World:
    """``load_world`` of the config's ``world``; a file that is missing or unreadable names the key too."""
    value = _get(cfg, key)
    if not isinstance(value, (str, Path)) or value == "":
        raise ConfigError(f"config key '{key}': expected a path to a world JSON file (e.g. envs/gridworld_6x6.json), "
                          f"got {value!r}")
    try:
        return load_world(value)
    except WorldError as e:
        if "field '" in str(e):
            raise
        raise WorldError(f"config key '{key}': {e}") from None


def check_training_inputs(argv: list[str], default_config: str = "sgda_cirl") -> tuple[Config, World]:
    """What a training recipe checks before the heavy imports: the config (keys, types, ranges), the world
    (fields and size), the files named by ``expert.demos`` and ``resume``, and ``output.dir``.

    Cheap (no torch, a few milliseconds), and the same checks main makes, so an input error answers
    before any work starts and before anything is written. Raises the error main would raise.
    """
    from ..model.cost import check_cost
    from .registry import learner_of

    cfg = load_config(default_config, argv)
    base = load_config(default_config, [])
    lrn, recipe_lrn = learner_of(cfg), learner_of(base)
    if lrn.family != recipe_lrn.family:                          # the learner family the recipe runs
        name = next((a.split("=", 1)[1] for a in argv if a.startswith("config=")), cfg.get("config_name"))
        raise ConfigError(f"config '{name}' trains algorithm {cfg.algorithm!r}, which this recipe does not (it runs "
                          f"{base.algorithm!r}); run it with {lrn.recipe}")
    world = world_of(cfg)
    check_cost(cfg, world, lrn.estimate_memory)  # memory the sizes imply, before anything is allocated
    input_file(cfg, "expert.demos", "demonstrations file")
    input_file(cfg, "resume", "training checkpoint")
    output_dir_for(cfg)
    if os.environ.get("CIRL_RL_CHECK") == "1":  # --check: the pieces' options and the files' contents too
        from .registry import check_config

        check_config(cfg, world.gamma)
        demos = input_file(cfg, "expert.demos", "demonstrations file")
        if demos is not None and lrn.family == "tabular":
            from ..model.demos import load_demonstrations
            try:
                load_demonstrations(demos, world)
            except InputError as e:
                raise type(e)(f"config key 'expert.demos': {e}") from None
        if cfg.get("resume"):
            check_resume_file(cfg.resume, world, cfg)
    return cfg, world


__all__ = [
    "announce",
    "check_resume_file",
    "check_training_inputs",
    "first_episode_mask",
    "input_file",
    "make_expert",
    "output_dir_for",
    "prepare",
    "resume_from",
    "run_cli",
    "sample_demonstrations",
    "summarise",
    "user_errors",
    "world_of",
    "write_outputs",
]


def make_expert(cmdp: TabularCMDP, beta: float, method: str = "dual_ascent") -> ExpertInfo:
    """The constrained soft-optimal expert of eq. (2.1) for the CMDP's reward (§4.1.2).

    ``dual_ascent``: the thesis's dual ascent on ``xi`` over exact soft solves (Newton steps);
    ``convex``: the exact convex program (Clarabel). Both agree to 1e-5 in occupancy (tested).
    """
    from ..core.trainer import ExpertInfo

    if method == "dual_ascent":
        sol = constrained.dual_ascent_expert(cmdp, beta)
        return ExpertInfo(r=cmdp.r.clone(), pi=sol.pi, mu=sol.mu, xi=sol.xi)
    if method == "convex":
        sol = constrained.solve_entropy_cmdp(cmdp, beta)
        mu = exact.occupancy(cmdp.P, cmdp.nu0, sol.pi, cmdp.gamma)
        return ExpertInfo(r=cmdp.r.clone(), pi=sol.pi, mu=mu, xi=getattr(sol, "xi", None))
    raise ConfigError(f"config key 'expert.method': unknown {method!r}; choose 'dual_ascent' or 'convex'")


def sample_demonstrations(cmdp: TabularCMDP, pi: torch.Tensor, n: int, horizon: int, seed: int,
                          runs: int | None = None) -> TensorDict:
    """``n`` expert trajectories of at most ``horizon`` steps through :class:`TabularEnv` (per run if ``runs``).

    Each row holds one episode from ``s0 ~ nu0``; steps after it ends are padding with ``mask`` False.

    Returns:
        TensorDict ``[n, horizon]`` (or ``[runs, n, horizon]``) in the TorchRL layout plus ``mask``.
    """
    from ..tabular.env import TabularEnv
    from ..tabular.policy import TabularPolicy

    batch = [n] if runs is None else [runs, n]
    env = TabularEnv(cmdp, batch_size=batch, max_steps=horizon, seed=seed,
                     positions=cmdp.world is not None)
    g = torch.Generator().manual_seed(seed + 7919)
    lp = torch.log(torch.as_tensor(pi, dtype=torch.float64).clamp_min(0))
    if runs is not None and lp.ndim == 2:
        lp = lp.expand(runs, *lp.shape)
    policy = TabularPolicy(lp, generator=g)
    with torch.no_grad():
        td = env.rollout(horizon, policy, break_when_any_done=False)
    td.set("mask", first_episode_mask(td))
    return td


#: outputs of a finished or running training run: a folder holding one is not written over
_RUN_OUTPUTS = ("checkpoint.pt", "summary.json")


def output_dir_for(cfg: Config) -> Path:
    """The run's output folder: ``output.dir``, or ``outputs/<config_name>/<timestamp>`` (a new one).

    Checked, not created: ``output.dir`` must not be a file (nor lie under one), and a folder that holds
    another run's outputs (``checkpoint.pt``, ``summary.json``) is refused, so they are never lost, unless
    this run resumes from that folder's checkpoint. Raises :class:`~cirl_rl.core.io.InputError` naming ``output.dir``.
    """
    out_cfg = cfg.get("output") or {}
    if out_cfg.get("dir"):
        out = check_output_dir(out_cfg["dir"], "output.dir")
        held = [f for f in _RUN_OUTPUTS if (out / f).exists()]
        resume = cfg.get("resume")
        if held and not (resume and Path(resume).resolve().parent == out.resolve()):
            raise InputError(f"config key 'output.dir': {out} already holds the outputs of a run ({', '.join(held)}), "
                             f"which this run would overwrite; choose a new folder (or leave output.dir unset for a "
                             f"timestamped one), or continue that run with resume={out / 'checkpoint.pt'}")
        return out
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = base = Path("outputs") / str(cfg.get("config_name", "run")) / stamp
    k = 1
    while out.exists():  # two runs started in the same second
        out, k = base.with_name(f"{stamp}-{k}"), k + 1
    return check_output_dir(out, "output.dir")


def _cached_expert(cfg: Config, cmdp: TabularCMDP, world: World) -> tuple[float, ExpertInfo]:
    """The LP value of the sanity check (§3.4.1) and the expert, through :func:`cirl_rl.core.cache.cached`."""
    from ..core.cache import cached
    from ..core.trainer import ExpertInfo

    fp = world.fingerprint()
    lp = cached("lp", {"fingerprint": fp}, lambda: {"value": torch.tensor(float(constrained.solve_lp(cmdp).value))})
    beta, method = float(cfg.expert.beta), str(cfg.expert.method)

    def compute():
        e = make_expert(cmdp, beta, method)
        return {"pi": e.pi, "mu": e.mu, **({"xi": e.xi} if e.xi is not None else {})}

    ex = cached("expert", {"fingerprint": fp, "beta": beta, "method": method}, compute)
    return float(lp["value"]), ExpertInfo(r=cmdp.r.clone(), pi=ex["pi"], mu=ex["mu"], xi=ex.get("xi"))


def _cached_demos(cfg: Config, cmdp: TabularCMDP, world: World, expert: ExpertInfo) -> TensorDict:
    from tensordict import TensorDict

    from ..core.cache import cached

    n, horizon, seed, runs = (int(cfg.expert.n_trajectories), int(cfg.expert.horizon), int(cfg.expert.seed),
                              int(cfg.runs))
    key = {"fingerprint": world.fingerprint(), "beta": float(cfg.expert.beta), "method": str(cfg.expert.method),
           "n": n, "horizon": horizon, "seed": seed, "runs": runs}

    def compute():
        td = sample_demonstrations(cmdp, expert.pi, n, horizon, seed=seed, runs=runs)
        return {"batch_size": torch.tensor(list(td.batch_size)), **dict(td.flatten_keys(".").items())}

    d = dict(cached("demos", key, compute))
    batch = [int(x) for x in d.pop("batch_size").tolist()]
    return TensorDict(d, batch_size=batch).unflatten_keys(".")


def prepare(cfg: Config) -> tuple[TabularCMDP, ExpertInfo, TensorDict, dict[str, Any]]:
    """World -> CMDP -> LP sanity check (§3.4.1) -> expert -> demonstrations, as the config says.

    The LP value, the expert and the sampled demonstrations come from the on-disk cache
    (:mod:`cirl_rl.core.cache`) when a run with the same world, config values and code made them before.
    """
    from ..model.cmdp import TabularCMDP
    from ..model.demos import load_demonstrations

    world = world_of(cfg)
    demos_path = input_file(cfg, "expert.demos", "demonstrations file")
    loaded = None
    if demos_path is not None:  # read and checked before any work
        try:
            loaded = load_demonstrations(demos_path, world)
        except InputError as e:
            raise type(e)(f"config key 'expert.demos': {e}") from None
    if cfg.get("resume"):
        check_resume_file(cfg.resume, world, cfg)
    torch.set_num_threads(int(cfg.get("threads", 1) or 1))
    cmdp = TabularCMDP.from_world(world)
    lp_value, expert = _cached_expert(cfg, cmdp, world)  # the LP raises ConstraintInfeasibleError naming b_values
    info: dict[str, Any] = {"lp_value": lp_value}
    costs = exact.expected_costs(expert.mu, cmdp.Psi, cmdp.gamma)
    print(f"{world.source}: {world.shape[0]}x{world.shape[1]} cells, {cmdp.n_actions} actions, "
          f"constraints {list(cmdp.constraint_ids)} with b={[round(x, 5) for x in cmdp.b.tolist()]}; "
          f"LP sanity check feasible (value {lp_value:.4f}); expert beta={cfg.expert.beta}: "
          f"xi={[round(x, 4) for x in (expert.xi.tolist() if expert.xi is not None else [])]}, "
          f"expected costs {[round(x, 5) for x in costs.tolist()]}", flush=True)
    if loaded is not None:
        demos = loaded.td
        info["demos"] = str(cfg.expert.demos)
    else:
        demos = _cached_demos(cfg, cmdp, world, expert)
        info["demos"] = f"sampled: {int(cfg.runs)} x {int(cfg.expert.n_trajectories)} x {int(cfg.expert.horizon)}"
    return cmdp, expert, demos, info


#: config keys a resumed run may change: how long it runs, what it writes and shows
_RESUME_FREE = ("max_iter", "resume", "output", "hooks", "threads", "world")  # world: by fingerprint


def _flat(d: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        out.update(_flat(v, key + ".") if isinstance(v, dict) else {key: v})
    return out


def check_resume_file(path: str | Path, world: World | None, cfg: dict | None = None,
                      fingerprint: str | None = None) -> dict:
    """The checkpoint named by ``resume``, read and checked before any work: a cirl-rl training checkpoint
    (state, config) of the same world and, with ``cfg``, of the same config (apart from ``max_iter``, the
    hooks, the output and ``threads``) and not past ``max_iter``. Returns its contents; else a
    :class:`ConfigError` naming the key (for another world: both worlds and the fields that differ)."""
    fingerprint = fingerprint or world.fingerprint()
    try:
        ck = torch_load(path, "checkpoint")
    except ValueError as e:
        raise ConfigError(f"config key 'resume': {e}") from None
    fmt = ck.get("format", "") if isinstance(ck, dict) else ""
    if not isinstance(fmt, str) or not fmt.startswith("cirl_rl.checkpoint"):
        raise ConfigError(f"config key 'resume': {path} is not a cirl-rl training checkpoint (field 'format' is "
                          f"{fmt!r}); pass the checkpoint.pt a recipe wrote")
    if not isinstance(ck.get("state"), dict) or not isinstance(ck.get("config"), dict):
        raise ConfigError(f"config key 'resume': {path} is not a complete cirl-rl training checkpoint (no "
                          f"state/config); pass the checkpoint.pt a recipe wrote")
    held = (ck.get("learner") or {}).get("algorithm") or ck["config"].get("algorithm")
    want = (cfg.get("algorithm") if cfg is not None else None)
    if held is not None and want is not None and held != want:   # the learner before the world
        from .registry import LEARNERS

        recipe = LEARNERS[held].recipe if held in LEARNERS else None
        raise ConfigError(f"config key 'resume': {path} holds a checkpoint of another learner (algorithm "
                          f"{held!r}, this config trains {want!r})"
                          + (f"; resume it with {recipe}" if recipe else ""))
    if ck.get("fingerprint") != fingerprint:
        raise ConfigError(f"config key 'resume': {path} was trained on another world: "
                          f"{_world_difference(ck, world, fingerprint)}; resume with its world= setting")
    try:
        done = int(ck["state"]["iteration"])
    except (KeyError, TypeError, ValueError):
        raise ConfigError(f"config key 'resume': {path} holds no iteration count (field 'state.iteration'); "
                          f"pass the checkpoint.pt a recipe wrote") from None
    if cfg is None:
        return ck
    plain = cfg.to_dict() if isinstance(cfg, Config) else dict(cfg)
    old, new = _flat(ck["config"]), _flat(plain)
    from ..core.schema import defaults

    # a key added to the schema after the checkpoint was written holds its default there
    old = {**{k: v for k, v in _flat(defaults()).items() if k not in old}, **old}
    diff = sorted(k for k in set(old) | set(new) if not k.startswith(_RESUME_FREE) and old.get(k) != new.get(k))
    if diff:
        shown = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in diff[:6])
        raise ConfigError(f"config key 'resume': {path} was trained with another config ({shown}); "
                          f"resume with the same settings (only max_iter, hooks.*, output.* and threads may change)")
    max_iter = int(plain.get("max_iter", done))
    if done > max_iter:
        raise ConfigError(f"config key 'resume': {path} is at iteration {done}, past max_iter={max_iter}; "
                          f"raise max_iter to continue")
    return ck


def resume_from(trainer: CIRLTrainer, path: str | Path) -> CIRLTrainer:
    """Continue ``trainer`` from the checkpoint at ``path`` (the ``resume`` config key).

    The checkpoint must come from the same world and the same config, apart from ``max_iter``, the
    hooks, the output and ``threads``; the run then continues bit-identically to one that was never
    interrupted (tests/test_trainer.py). A mismatch is a :class:`ConfigError` naming the keys (and, for
    another world, both worlds and the fields that differ): :func:`check_resume_file`, which
    :func:`prepare` already ran before any work.
    """
    ck = check_resume_file(path, trainer.cmdp.world, trainer.cfg, trainer.cmdp.fingerprint())
    try:
        trainer.load_state_dict(ck["state"])
    except (KeyError, TypeError, RuntimeError) as e:
        raise ConfigError(f"config key 'resume': {path} does not hold a complete training state "
                          f"({type(e).__name__}: {str(e)[:100]}); pass the checkpoint.pt a recipe wrote") from None
    return trainer


def _world_difference(ck: dict, here: World | None, fingerprint: str) -> str:
    """``the checkpoint's world <fp> (<file>) is not this run's world <fp> (<file>); fields that differ: ...``."""
    from ..model.demos import world_diff

    cw = ck.get("world") if isinstance(ck.get("world"), dict) else None
    ck_cfg = ck.get("config") if isinstance(ck.get("config"), dict) else {}
    name = (cw or {}).get("name") or ck_cfg.get("world") or "its world file"
    theirs = f"{ck.get('fingerprint', 'unknown')} ({name})"
    ours = f"{fingerprint} ({here.source if here is not None else 'a CMDP built from arrays'})"
    fields = world_diff(cw, here.to_dict()) if cw is not None and here is not None else []
    return (f"the checkpoint's world {theirs} is not this run's world {ours}; fields that differ: "
            f"{', '.join(fields) if fields else 'none listed'}")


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
        **_per_run_settings(trainer.cfg),
        **convergence_summary(trainer),
    }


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
                f"last {hook.window} checks, {hook.every} iterations apart, after >= {hook.min_iter} iterations; "
                f"training stops when every run has (max_iter is the cap)"}}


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


def print_summary(summary: dict[str, Any], out: Path, file=sys.stdout) -> None:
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
    t = summary["time_per_iteration_s"]
    print(f"  {'time per run-iteration':32s} {t['per_run'] * 1e3:.4f} ms", file=file)
    print(f"outputs in {out}", file=file)
