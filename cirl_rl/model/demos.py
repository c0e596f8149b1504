"""Expert demonstrations on disk: a TensorDict ``[N, T]`` plus the world, its fingerprint and the config.

File layout (``torch.save`` of plain tensors and JSON-able values, loadable with
``weights_only=True``)::

    {"format": "cirl_rl.demonstrations/1",
     "demos": {key: tensor, ...}, "batch_size": [N, T],   # the TensorDict, flattened keys
     "world": {...}, "fingerprint": "…",                   # World.to_dict() and World.fingerprint()
     "config": {...},                                      # how they were made (beta, gamma, seed, …)
     "expert": {"pi": [S, A], "mu": [S, A], "xi": [K]}}    # optional: the exact expert

Loading against a different world fails with a :class:`DemoWorldMismatchError` that names the
file, both fingerprints and the fields that differ (the thesis left this check to humans,
§3.4.1, footnote 1).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from ..core.io import InputError, atomic_torch_save, torch_load
from .demo_data import Demonstrations, DemoWorldMismatchError
from .world import World, world_from_dict

__all__ = ["DemoWorldMismatchError", "Demonstrations", "load_demonstrations", "save_demonstrations"]

FORMAT = "cirl_rl.demonstrations/1"
#: the continuous demonstrations of :mod:`cirl_rl.continuous.expert` (refused here with a pointer to their loader)
CONTINUOUS_FORMAT = "cirl_rl.continuous_demos/1"


def save_demonstrations(path: str | Path, td: TensorDict, world: World, config: dict[str, Any] | None = None,
                        expert: dict[str, torch.Tensor] | None = None) -> Path:
    """Write demonstrations atomically (see the module docstring for the layout)."""
    flat = td.flatten_keys(".")
    payload = {
        "format": FORMAT,
        "demos": {k: v.detach().cpu() for k, v in flat.items()},
        "batch_size": list(td.batch_size),
        "world": world.to_dict(),
        "fingerprint": world.fingerprint(),
        "config": dict(config or {}),
        "expert": {k: torch.as_tensor(v).detach().cpu() for k, v in (expert or {}).items()},
    }
    return atomic_torch_save(payload, path)


def world_diff(a: dict, b: dict) -> list[str]:
    """The fields of two world dicts (``World.to_dict()``) that define different CMDPs."""
    keys = sorted(set(a) | set(b))
    return [k for k in keys if k not in ("description", "source", "name", "action_names") and a.get(k) != b.get(k)]


_diff = world_diff

#: keys every demonstrations TensorDict holds (the estimators and the cloned target read them)
_REQUIRED_KEYS = ("observation", "action", "step_count", "next.observation", "next.terminated")


def _check_payload(path: Path, data: dict) -> None:
    """The demonstrations file holds what its format says: a TensorDict of integer states and actions in
    range of its world, one batch size. Else an :class:`InputError` naming the file and the field."""
    def bad(fld, msg):
        return InputError(f"{path}: field '{fld}': {msg}; regenerate the file with `python recipes/make_expert.py`")

    demos, bs = data.get("demos"), data.get("batch_size")
    if not isinstance(data.get("world"), dict):
        raise bad("world", "missing or not a world dict")
    if not isinstance(data.get("fingerprint"), str):
        raise bad("fingerprint", "missing or not a string")
    if not isinstance(demos, dict) or not all(isinstance(v, torch.Tensor) for v in demos.values()):
        raise bad("demos", "missing or not a mapping of tensors")
    if not (isinstance(bs, (list, tuple)) and len(bs) in (2, 3) and all(isinstance(x, int) and x >= 1 for x in bs)):
        raise bad("batch_size", f"expected [N, T] (or [R, N, T]) positive integers, got {bs!r}")
    missing = [k for k in _REQUIRED_KEYS if k not in demos]
    if missing:
        raise bad("demos", f"lacks the keys {missing} (a TorchRL rollout holds them)")
    for k, v in demos.items():
        if tuple(v.shape[: len(bs)]) != tuple(bs):
            raise bad(f"demos.{k}", f"shape {list(v.shape)} does not start with batch_size {list(bs)}")
    for k in ("observation", "next.observation", "action", "step_count"):
        v = demos[k]
        if v.dtype.is_floating_point or v.dtype.is_complex or v.dtype == torch.bool:
            raise bad(f"demos.{k}", f"expected integers, got {v.dtype}")


def _check_ranges(path: Path, demos: dict, world: World) -> None:
    for k, n in (("observation", world.n_states), ("next.observation", world.n_states), ("action", world.n_actions)):
        v = demos[k]
        if v.numel() and (int(v.min()) < 0 or int(v.max()) >= n):
            raise InputError(f"{path}: field 'demos.{k}': values in [{int(v.min())}, {int(v.max())}], outside "
                             f"[0, {n}) of its world ({world.shape[0]}x{world.shape[1]} cells, {world.n_actions} "
                             f"actions); the file is corrupt or from another world: regenerate it")
    if demos["step_count"].numel() and int(demos["step_count"].min()) < 0:
        raise InputError(f"{path}: field 'demos.step_count': negative step counts; regenerate the file")


def load_demonstrations(path: str | Path, world: World | None = None) -> Demonstrations:
    """Load demonstrations; with ``world``, check that they were recorded in that world.

    Raises:
        DemoWorldMismatchError: the file's world fingerprint differs from ``world``'s.
        ValueError: the file is not a demonstrations file.
    """
    path = Path(path)
    from .bag_demos import is_rosbag2, load_bag_demonstrations  # a ROS 2 bag: poses -> cells (bag_demos.py)

    if is_rosbag2(path):
        return load_bag_demonstrations(path, world)
    data = torch_load(path, "demonstrations file")
    if isinstance(data, dict) and data.get("format") == CONTINUOUS_FORMAT:
        raise InputError(f"{path}: is a continuous demonstrations file ({CONTINUOUS_FORMAT!r}, poses in metres), "
                         f"not a tabular one; load it with "
                         f"cirl_rl.continuous.expert.load_continuous_demonstrations(path, world, params)")
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"{path}: not a cirl-rl demonstrations file (field 'format' should be {FORMAT!r}); "
                         f"make one with `python recipes/make_expert.py`")
    _check_payload(path, data)
    file_world = world_from_dict(data["world"], source=f"{path}[world]")
    _check_ranges(path, data["demos"], file_world)
    if world is not None and world.fingerprint() != data["fingerprint"]:
        fields = _diff(data["world"], world.to_dict())
        raise DemoWorldMismatchError(
            f"{path}: demonstrations were recorded in world {data['fingerprint']} but are loaded against "
            f"world {world.fingerprint()} ({world.source}); fields that differ: {', '.join(fields) or 'none listed'}. "
            f"Regenerate them with `python recipes/make_expert.py world={world.source}` or load the world they came from.")
    try:
        td = TensorDict(data["demos"], batch_size=data["batch_size"]).unflatten_keys(".")
    except (RuntimeError, ValueError, KeyError) as e:
        raise InputError(f"{path}: field 'demos': not a TensorDict ({type(e).__name__}: {str(e)[:100]}); "
                         f"regenerate the file with `python recipes/make_expert.py`") from None
    return Demonstrations(td=td, world=file_world, fingerprint=data["fingerprint"],
                          config=data.get("config", {}), expert=data.get("expert", {}))
