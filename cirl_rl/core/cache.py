"""An on-disk cache of the exact, deterministic pieces a run starts from (the LP value, the expert, the
sampled demonstrations, the cloned dual target), so that the second run on a world starts at once.

Where: ``$CIRL_RL_CACHE`` (default ``~/.cache/cirl_rl``); ``CIRL_RL_CACHE=off`` disables it. An entry is
keyed by a hash of its kind, the caller's key (the world fingerprint and the config values the piece
depends on) and the code version (a hash of the sources that compute the pieces: a change recomputes).
Entries are written atomically; an entry that cannot be read (truncated, corrupt, from another key) is
recomputed and rewritten, never an error. A cache folder that cannot be written only costs the reuse.

    from cirl_rl.core.cache import cached
    out = cached("expert", {"fingerprint": world.fingerprint(), "beta": 0.1}, lambda: {"pi": pi, "mu": mu})
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["cache_dir", "cache_path", "cached", "code_version", "digest"]

_OFF = ("off", "0", "false", "no", "none")
_FORMAT = "cirl_rl.cache/1"
_VERSION: list[str] = []


def cache_dir() -> Path | None:
    """The cache folder, or ``None`` when ``CIRL_RL_CACHE`` is ``off`` (or ``0``, ``false``, ``no``)."""
    env = os.environ.get("CIRL_RL_CACHE")
    if env is not None and env.strip().lower() in _OFF + ("",):
        return None
    return Path(env).expanduser() if env else Path.home() / ".cache" / "cirl_rl"


#: the modules whose code computes cached values (the world's tensors, the exact solvers, the sampler and the
#: estimators); a change in any of them recomputes every entry. The callers' keys hold their own settings.
_SOURCES = ("__init__.py", "model/world.py", "model/world_grid.py", "model/world_fields.py", "model/world_memory.py",
            "model/world_sections.py", "model/world_checks.py", "model/cmdp.py", "model/exact.py",
            "model/constrained.py", "model/constrained_results.py", "model/constrained_feasibility.py",
            "model/constrained_solvers.py", "model/constrained_dual.py", "tabular/policy.py", "model/estimation.py",
            "tabular/collectors.py", "tabular/collectors_alias.py", "tabular/collectors_tables.py",
            "tabular/collectors_batch.py", "tabular/collectors_simulation.py", "tabular/env.py", "app/experiment.py",
            "app/setup.py", "core/cache.py", "core/version.py")


def code_version() -> str:
    """Hash of the package version, the torch and numpy versions (their random streams) and the sources in
    ``_SOURCES`` (computed once per process)."""
    if not _VERSION:
        import numpy
        import torch

        from .version import __version__

        root = Path(__file__).resolve().parents[1]   # the package
        h = hashlib.sha256(f"{__version__} torch {torch.__version__} numpy {numpy.__version__}".encode())
        for name in _SOURCES:
            p = root / name
            h.update(name.encode())
            h.update(p.read_bytes())   # a source moved without this list: FileNotFoundError, never a stale key
        _VERSION.append(h.hexdigest()[:16])
    return _VERSION[0]


def digest(*tensors) -> str:
    """A short hash of tensors' shapes, dtypes and bytes, for a cache key (e.g. of a cloned policy)."""
    h = hashlib.sha256()
    for t in tensors:
        t = t.detach().cpu().contiguous()
        h.update(f"{tuple(t.shape)}{t.dtype}".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()[:24]


def _key_text(kind: str, key: dict[str, Any]) -> str:
    return json.dumps({"kind": kind, "key": key, "code": code_version()}, sort_keys=True, default=str)


def cache_path(kind: str, key: dict[str, Any]) -> Path | None:
    """Where the entry ``(kind, key)`` lives (``None`` when the cache is off)."""
    d = cache_dir()
    if d is None:
        return None
    digest = hashlib.sha256(_key_text(kind, key).encode()).hexdigest()[:32]
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in kind)[:40]
    return d / f"{safe}-{digest}.pt"


def cached(kind: str, key: dict[str, Any], compute: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """``compute()`` (a dict of tensors) through the cache: read the entry for ``(kind, key)`` if it is
    there and sound, else compute it and store it atomically.

    Args:
        kind: what is cached, e.g. ``"expert"``, ``"demos"``, ``"cloned_target"``.
        key: everything the result depends on besides the code: the world fingerprint and the config
            values that matter (JSON-able). Two calls with equal ``kind`` and ``key`` share an entry.
        compute: makes the value, a ``dict[str, torch.Tensor]`` (numbers and strings are allowed too).

    Returns:
        The value; loaded entries are fresh tensors (callers may modify them).
    """
    path = cache_path(kind, key)
    if path is None:
        return compute()
    import torch

    text = _key_text(kind, key)
    try:
        if path.is_file():
            entry = torch.load(path, map_location="cpu", weights_only=True)
            if isinstance(entry, dict) and entry.get("format") == _FORMAT and entry.get("key") == text \
                    and isinstance(entry.get("value"), dict):
                return entry["value"]
    except Exception:  # noqa: BLE001 - truncated, corrupt or foreign: recompute
        pass
    value = compute()
    try:
        from .io import atomic_torch_save

        atomic_torch_save({"format": _FORMAT, "key": text, "value": value}, path)
    except (OSError, RuntimeError):  # read-only or full disk: the run goes on without the reuse
        pass
    return value
