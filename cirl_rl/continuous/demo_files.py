"""Continuous demonstrations on disk: :func:`save_continuous_demonstrations` and
:func:`load_continuous_demonstrations`, with the world fingerprint check of :mod:`cirl_rl.model.demos` and a
check of the env parameters (:class:`DemoParamsMismatchError`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from ..core.io import InputError, atomic_torch_save, fmt_num, torch_load
from ..model.demos import CONTINUOUS_FORMAT, DemoWorldMismatchError, world_diff
from ..model.demos import FORMAT as TABULAR_FORMAT
from ..model.world import World, world_from_dict

__all__ = ["FORMAT", "DemoParamsMismatchError", "load_continuous_demonstrations", "save_continuous_demonstrations"]

FORMAT = CONTINUOUS_FORMAT


class DemoParamsMismatchError(DemoWorldMismatchError):
    """Continuous demonstrations recorded with other env parameters (``dt``, ``v_max``, ...) than asked for."""



_REQUIRED_KEYS = ("observation", "action", "pose", "next.observation", "next.pose", "next.terminated")


def _params_dict(params: Any) -> dict[str, Any]:
    d = params.to_dict() if hasattr(params, "to_dict") else dict(params)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def save_continuous_demonstrations(path: str | Path, td: TensorDictBase, world: World, params: Any,
                                   meta: dict[str, Any] | None = None) -> Path:
    """Write continuous demonstrations atomically.

    Layout (``torch.save`` of plain tensors and JSON-able values, loadable with ``weights_only=True``)::

        {"format": "cirl_rl.continuous_demos/1",
         "demos": {key: tensor}, "batch_size": [n, T],   # the TensorDict, keys flattened with "."
         "world": {...}, "fingerprint": "...",            # World.to_dict(), World.fingerprint()
         "params": {...},                                 # UnicycleParams.to_dict()
         "meta": {...}}                                   # free-form: seed, beta, the expert's metrics, ...
    """
    flat = td.flatten_keys(".")
    payload = {
        "format": FORMAT,
        "demos": {k: v.detach().cpu() for k, v in flat.items()},
        "batch_size": list(td.batch_size),
        "world": world.to_dict(),
        "fingerprint": world.fingerprint(),
        "params": _params_dict(params),
        "meta": dict(meta or {}),
    }
    return atomic_torch_save(payload, path)


def load_continuous_demonstrations(path: str | Path, world: World, params: Any = None
                                   ) -> tuple[TensorDict, Any, dict[str, Any]]:
    """Load continuous demonstrations recorded in ``world`` (and, if given, with env ``params``).

    Returns:
        ``(td, params, meta)``: the TensorDict ``[n, T]``, the file's
        :class:`~cirl_rl.continuous.unicycle.UnicycleParams` and its ``meta`` dict.

    Raises:
        DemoWorldMismatchError: the file's world fingerprint differs from ``world``'s (the message
            names the file and the fields that differ).
        DemoParamsMismatchError: the file's env parameters differ from ``params`` (names the fields).
        InputError: not a continuous demonstrations file (a tabular one says which loader to use).
    """
    from .unicycle import UnicycleParams

    path = Path(path)
    data = torch_load(path, "continuous demonstrations file")
    fmt = data.get("format") if isinstance(data, dict) else None
    if fmt == TABULAR_FORMAT:
        raise InputError(f"{path}: is a tabular demonstrations file ({TABULAR_FORMAT!r}, cell indices), not a "
                         f"continuous one; load it with cirl_rl.model.demos.load_demonstrations, or record continuous "
                         f"ones with cirl_rl.continuous.expert.collect_demonstrations")
    if fmt != FORMAT:
        raise InputError(f"{path}: not a cirl-rl continuous demonstrations file (field 'format' should be "
                         f"{FORMAT!r}, got {fmt!r}); make one with cirl_rl.continuous.expert.collect_demonstrations "
                         f"and save_continuous_demonstrations")

    def bad(fld, msg):
        return InputError(f"{path}: field '{fld}': {msg}; regenerate the file with save_continuous_demonstrations")

    demos, bs = data.get("demos"), data.get("batch_size")
    if not isinstance(data.get("world"), dict) or not isinstance(data.get("fingerprint"), str):
        raise bad("world", "missing world dict or fingerprint")
    if not isinstance(data.get("params"), dict):
        raise bad("params", "missing or not a dict of env parameters")
    if not isinstance(demos, dict) or not all(isinstance(v, torch.Tensor) for v in demos.values()):
        raise bad("demos", "missing or not a mapping of tensors")
    if not (isinstance(bs, (list, tuple)) and len(bs) >= 1 and all(isinstance(x, int) and x >= 1 for x in bs)):
        raise bad("batch_size", f"expected positive integers such as [n, T], got {bs!r}")
    missing = [k for k in _REQUIRED_KEYS if k not in demos]
    if missing:
        raise bad("demos", f"lacks the keys {missing}")
    for k, v in demos.items():
        if tuple(v.shape[: len(bs)]) != tuple(bs):
            raise bad(f"demos.{k}", f"shape {list(v.shape)} does not start with batch_size {list(bs)}")

    if world.fingerprint() != data["fingerprint"]:
        fields = world_diff(data["world"], world.to_dict())
        raise DemoWorldMismatchError(
            f"{path}: continuous demonstrations were recorded in world {data['fingerprint']} but are loaded "
            f"against world {world.fingerprint()} ({world.source}); fields that differ: "
            f"{', '.join(fields) or 'none listed'}. Record them again in this world or load the world they came from.")
    world_from_dict(data["world"], source=f"{path}[world]")  # the stored world is itself valid
    try:
        file_params = UnicycleParams.from_dict(data["params"])
    except (TypeError, ValueError, KeyError) as e:
        raise bad("params", f"not valid env parameters ({type(e).__name__}: {str(e)[:120]})") from None
    if params is not None:
        want, have = _params_dict(params), _params_dict(file_params)
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        if diff:
            shown = ", ".join(f"{k} (file {fmt_num(have.get(k))}, asked {fmt_num(want.get(k))})" for k in diff)
            raise DemoParamsMismatchError(
                f"{path}: continuous demonstrations were recorded with other env parameters; fields that differ: "
                f"{shown}. Record them again with these parameters or pass the file's (params=None).")
    try:
        td = TensorDict(data["demos"], batch_size=bs).unflatten_keys(".")
    except (RuntimeError, ValueError, KeyError) as e:
        raise bad("demos", f"not a TensorDict ({type(e).__name__}: {str(e)[:100]})") from None
    return td, file_params, dict(data.get("meta") or {})
