"""Export a learned reward as a plain table (``.npz`` and ``.json``), usable without cirl-rl.

    python -m cirl_rl.export outputs/sgda_cirl/<stamp>/checkpoint.pt            # -> reward.npz, reward.json beside it
    python -m cirl_rl.export outputs/.../checkpoint.pt out=exported/ name=sgda   # (--out, --name: the same)

Both files hold the same content:

* ``reward`` ``[R, S, A]`` float64: the learned reward ``r_w = Phi w`` of each run (the checkpoint's
  reported iterate), state ``s = i * ny + j`` for cell ``(i, j)``, actions in the world's order;
* ``cells`` ``[S, 2]`` ``(i, j)``, ``positions_m`` ``[S, 2]`` world-frame cell centres (metres),
  ``actions`` ``[A, 2]`` moves in cells, ``action_names``, ``exit`` ``[S]`` and ``constrained``
  ``[S, K]`` masks, ``constraint_ids``, ``b`` ``[K]`` (expected discounted cost), ``gamma``;
* ``xi`` ``[R, K]`` the learned constraint multipliers (the Lagrangian reward is ``r - Psi xi``);
* the JSON also has the world dict (``world``), the source checkpoint and the conventions below.

Conventions. Rewards are identified up to a constant. Exits are absorbing and keep paying
``r(exit)`` every step; an environment that *ends* the episode at an exit must add
``gamma / (1 - gamma) * mean_a r(exit, a)`` on entering it (what ``cirl_rl``'s envs do), or a
constant shift of the table will change which behaviour is optimal. Cells constrained in the
source world may hold 0 by design (state features without the constrained cells, §4.1.5).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..core.io import atomic_write, atomic_write_json
from .checkpoint import LoadedCheckpoint, load_checkpoint

__all__ = ["FORMAT", "export_reward", "load_reward_table", "reward_table"]

FORMAT = "cirl_rl.reward_table/1"
_CONVENTIONS = {
    "state_index": "s = i * ny + j for cell (i, j); i along x, j along y",
    "reward": "r[run, s, a]; identified up to a constant",
    "exits": "absorbing: r(exit) is paid every step for ever; an episodic env adds gamma / (1 - gamma) * "
             "mean_a r(exit, a) on the step that enters the exit",
    "b": "bounds the expected discounted cumulative cost E[sum_t gamma^t psi_k]",
    "lagrangian_reward": "r - sum_k xi[k] * constrained[:, k] (eq. (2.3))",
}


def reward_table(ck: LoadedCheckpoint) -> dict[str, Any]:
    """The plain arrays of a checkpoint's learned reward and its world (numpy)."""
    w = ck.world
    if w is None:
        raise ValueError(f"{ck.source}: the checkpoint holds no world (a CMDP built from arrays); a reward table "
                         f"needs the grid to say which cell each state is")
    S = w.n_states
    cells = np.array([w.cell_of_state(s) for s in range(S)], dtype=np.int64)
    return {
        "format": FORMAT,
        "reward": ck.reward.detach().cpu().double().numpy(),
        "xi": ck.xi.detach().cpu().double().numpy(),
        "cells": cells,
        "positions_m": w.state_positions(),
        "shape": np.array(w.shape, dtype=np.int64),
        "actions": np.asarray(w.actions, dtype=np.int64),
        "action_names": np.array(w.action_names),
        "exit": w.exit_mask(),
        "constrained": w.constraint_masks(),
        "constraint_ids": np.array(w.constraint_ids),
        "b": np.array([w.b[c] for c in w.constraint_ids], dtype=np.float64),
        "gamma": np.float64(w.gamma),
    }


def export_reward(checkpoint: str | Path | LoadedCheckpoint, out: str | Path | None = None,
                  name: str = "reward") -> tuple[Path, Path]:
    """Write ``<out>/<name>.npz`` and ``<out>/<name>.json`` (``out`` defaults to the checkpoint's folder)."""
    ck = checkpoint if isinstance(checkpoint, LoadedCheckpoint) else load_checkpoint(checkpoint)
    out = Path(out) if out is not None else Path(ck.source).parent
    out.mkdir(parents=True, exist_ok=True)
    tab = reward_table(ck)
    npz = atomic_write(out / f"{name}.npz", lambda f: np.savez(f, **tab))
    doc = {k: (v.tolist() if isinstance(v, np.ndarray) else (float(v) if isinstance(v, np.floating) else v))
           for k, v in tab.items()}
    doc.update({"source_checkpoint": str(ck.source), "config_name": ck.config.get("config_name"),
                "iterations": ck.iteration, "world": ck.world.to_dict(), "conventions": _CONVENTIONS})
    js = atomic_write_json(out / f"{name}.json", doc)
    return Path(npz), Path(js)


def load_reward_table(path: str | Path) -> dict[str, np.ndarray]:
    """Read an exported table (``.npz`` or ``.json``) back as numpy arrays; ``reward`` is ``[R, S, A]``."""
    import zipfile

    from ..core.io import InputError, load_json_text, read_text

    path = Path(path)
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise InputError(f"{path}: no such reward table; check the path") from None
        except (zipfile.BadZipFile, EOFError, ValueError, OSError, KeyError) as e:
            raise InputError(f"{path}: not a readable .npz reward table ({type(e).__name__}: it is truncated or not an "
                             f"archive); export it again with python -m cirl_rl.export") from None
        fmt = str(data.get("format", ""))
    elif path.suffix == ".json":
        raw = load_json_text(read_text(path, "reward table"), str(path))
        fmt = raw.get("format", "") if isinstance(raw, dict) else ""
        data = {k: np.asarray(v) for k, v in raw.items() if k not in ("world", "conventions", "source_checkpoint",
                                                                       "config_name", "iterations", "format")}
    else:
        raise ValueError(f"{path}: not a reward table; pass the .npz or .json that cirl_rl.model.export wrote")
    if fmt != FORMAT:
        raise ValueError(f"{path}: field 'format' is {fmt!r}, not {FORMAT!r}; pass a file that cirl_rl.model.export wrote")
    if "reward" not in data:
        raise InputError(f"{path}: field 'reward' is missing; export it again with python -m cirl_rl.export")
    data["reward"] = np.asarray(data["reward"], dtype=np.float64)
    return data
