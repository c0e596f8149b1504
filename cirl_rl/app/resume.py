"""Resuming: the checkpoint named by ``resume``, checked against the run's world and config, then loaded into
the trainer."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..core.config import Config, ConfigError
from ..core.io import torch_load
from ..model.world import World

if TYPE_CHECKING:

    from ..core.trainer import CIRLTrainer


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
    if new.get("env.budget_seconds") is None and new.get("env.budget") == "tracker":
        new["env.budget_seconds"] = old.get("env.budget_seconds")   # derived at set-up, deterministically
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
