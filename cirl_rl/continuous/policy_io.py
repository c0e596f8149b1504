"""A continuous checkpoint's actor, ready to drive a robot: ``pose -> (v, omega)``.

``recipes/sac_cirl.py`` writes a training checkpoint (``format: cirl_rl.checkpoint/1``, ``config.algorithm:
sac``) whose ``state.policy`` holds the actor of every run (``[R, ...]`` ensemble weights). :func:`load_continuous_policy`
rebuilds run ``run``'s actor alone (an ``R = 1`` network) with the world and env params it was trained with,
and checks a given world against the checkpoint's fingerprint.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..core.io import InputError, torch_load
from ..model.checkpoint import policy_kind
from ..model.world import World, world_from_dict

__all__ = ["ContinuousPolicy", "is_continuous_checkpoint", "load_continuous_policy"]


@dataclass
class ContinuousPolicy:
    """Run ``run``'s actor of a SAC-CIRL checkpoint, with the world and the env params it was trained in.

    :meth:`act` maps poses to twists within the env's bounds: the actor's mode (deterministic) by default.
    """

    actor: torch.nn.Module
    world: World
    params: object           # cirl_rl.continuous.unicycle.UnicycleParams
    run: int
    source: str

    def act(self, pose, deterministic: bool = True) -> np.ndarray:
        """``pose[..., 3]`` (x, y, theta; metres, radians) -> ``(v, omega)[..., 2]`` (m/s, rad/s), numpy float64."""
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        from .unicycle import observation_from_pose

        p = torch.as_tensor(np.asarray(pose, dtype=np.float32))
        lead = p.shape[:-1]
        obs = observation_from_pose(p.reshape(1, -1, 3))                              # [1, B, 4]: run dim 1
        td = TensorDict({"observation": obs}, batch_size=obs.shape[:-1])
        kind = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
        with torch.no_grad(), set_exploration_type(kind):
            a = self.actor(td)["action"]
        return a.reshape(*lead, 2).double().numpy()


def is_continuous_checkpoint(path: str | Path) -> bool:
    """True if ``path`` is a training checkpoint of a continuous learner (``algorithm: sac``); False for any other
    file, or none."""
    if not Path(path).is_file():
        return False
    try:
        data = torch_load(Path(path), "training checkpoint")
    except (InputError, OSError):
        return False
    return isinstance(data, dict) and isinstance(data.get("config"), dict) and policy_kind(data) == "module"


def load_continuous_policy(path: str | Path, world: World | None = None, run: int = 0) -> ContinuousPolicy:
    """Run ``run``'s actor of the SAC-CIRL checkpoint at ``path``.

    Raises :class:`~cirl_rl.core.io.InputError` naming the file and the fix when it is not a continuous checkpoint,
    when ``run`` is out of range, or when ``world`` is not the world it was trained in (by fingerprint).
    """
    from .build import env_params
    from .networks import make_actor, select_run
    from .unicycle import UnicycleParams

    path = Path(path)
    data = torch_load(path, "training checkpoint")
    fmt = data.get("format", "") if isinstance(data, dict) else ""
    if not (isinstance(fmt, str) and fmt.startswith("cirl_rl.checkpoint")):
        raise InputError(f"{path}: not a cirl-rl training checkpoint (field 'format' is {fmt!r}); pass the "
                         "checkpoint.pt that recipes/sac_cirl.py wrote")
    cfg = data.get("config") or {}
    if policy_kind(data) != "module":
        raise InputError(f"{path}: a tabular checkpoint (algorithm {cfg.get('algorithm')!r}), not a continuous one; "
                         "load it with cirl_rl.model.checkpoint.load_policy")
    st = data.get("state", {}).get("policy")
    if not isinstance(st, dict) or not st:
        raise InputError(f"{path}: field 'state.policy' (the actor's weights) is missing; the file is not a "
                         "complete SAC-CIRL checkpoint")
    R = int(next(iter(st.values())).shape[0])
    if not 0 <= int(run) < R:
        raise InputError(f"{path}: run={run} out of range, the checkpoint holds {R} runs (0..{R - 1})")
    trained_in = world_from_dict(data["world"], source=f"{path} (world)")
    if world is not None and world.fingerprint() != data.get("fingerprint", trained_in.fingerprint()):
        raise InputError(f"{path}: trained in world {trained_in.source!r}, not in {world.source!r} (fingerprints "
                         "differ); pass the world file it was trained in")
    from ..core.config import Config

    params: UnicycleParams = env_params(Config.wrap(cfg))
    sac = cfg["sac"]
    low = torch.tensor([-params.v_max, -params.omega_max], dtype=torch.float32)
    # a normalised actor's input box travels with its weights (absent from checkpoints before sac.normalise)
    box: dict = {}
    if any(k.endswith("in_centre") for k in st):
        box = {"in_centre": torch.zeros(4), "in_scale": torch.ones(4)}
    freq = [v for k, v in st.items() if k.endswith("in_freq")]       # and its Fourier basis (sac.fourier)
    if box and freq:
        box["in_freq"] = torch.zeros(4, int(freq[0].shape[-1]))
    grid = [v for k, v in st.items() if k.endswith("cell_grid")]     # the grid of sac.cell_embedding
    if grid:
        g = grid[0][0].tolist()
        box["cells"] = (g[:2], g[2], (int(g[3]), int(g[4])))
    actor = make_actor(1, 4, low, -low, int(sac["hidden"]), int(sac["depth"]), obs_box=box)
    actor.load_state_dict(select_run(st, int(run)))
    actor.eval()
    return ContinuousPolicy(actor=actor, world=world or trained_in, params=params, run=int(run), source=str(path))
