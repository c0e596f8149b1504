"""Loading what training produced: a whole checkpoint (:func:`load_checkpoint`), or a policy to roll
out from a training checkpoint or an expert/demonstrations file (:func:`load_policy`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from ..core.config import Config
from ..core.io import InputError, torch_load
from .world import World, world_from_dict

__all__ = ["LoadedCheckpoint", "LoadedPolicy", "load_checkpoint", "load_policy"]


@dataclass
class LoadedCheckpoint:
    """Everything a training checkpoint holds, as the trainer reported it. Tables have the run dim ``R``.

    Attributes:
        config: the resolved config. world: the world (``None`` for a CMDP built from arrays).
        reward: the learned reward ``r_w = Phi w`` ``[R, S, A]`` (from the averaged ``w`` when the run averaged).
        policy: the reported policy ``[R, S, A]`` (probabilities; averaged iterate when the run averaged).
        Q: ``[R, S, A]``. w: ``[R, D]`` (the reported one). xi: ``[R, K]``. iteration: iterations done.
        history: the evaluation history (``iteration`` and a ``[E, R]`` tensor per metric).
        expert: the exact expert's ``r``, ``pi`` and ``mu``. state: the raw state (for resuming).
    """

    config: Config
    world: World | None
    reward: torch.Tensor
    policy: torch.Tensor
    Q: torch.Tensor
    w: torch.Tensor
    xi: torch.Tensor
    iteration: int
    history: dict
    expert: dict
    state: dict
    source: str

    @property
    def runs(self) -> int:
        return int(self.policy.shape[0])

    def policy_of(self, run: int = 0) -> LoadedPolicy:
        """Run ``run``'s policy with its world, ready to roll out (as :func:`load_policy`)."""
        if not 0 <= run < self.runs:
            raise ValueError(f"{self.source}: run={run} out of range, the checkpoint holds {self.runs} runs")
        if self.world is None:
            raise ValueError(f"{self.source}: the checkpoint holds no world (a CMDP built from arrays); "
                             f"roll the policy out in that CMDP directly")
        return LoadedPolicy(world=self.world, probs=self.policy[run].to(torch.float64), source=self.source)


def load_checkpoint(path: str | Path) -> LoadedCheckpoint:
    """Load a training checkpoint (``checkpoint.pt`` of a recipe): reward, policy, Q, w, xi, the config
    and the world. Raises ``ValueError`` naming the file when it is not one."""
    path = Path(path)
    data = torch_load(path, "training checkpoint")
    fmt = data.get("format", "") if isinstance(data, dict) else ""
    fmt = fmt if isinstance(fmt, str) else ""
    if not fmt.startswith("cirl_rl.checkpoint"):
        raise InputError(f"{path}: not a cirl-rl training checkpoint (field 'format' is {fmt!r}); "
                         f"pass the checkpoint.pt a recipe wrote")
    return _from_data(data, path)


_STATE_KEYS = ("reward", "policy_log_probs", "Q", "w", "xi", "iteration", "history")


def policy_kind(data: dict) -> str | None:
    """What policy a training checkpoint holds: ``"table"`` (a tabular learner's ``policy_log_probs``) or
    ``"module"`` (a network's weights, SAC-CIRL); ``None`` if it is not a checkpoint. The checkpoint says so in
    ``learner.policy``; a checkpoint written before that field is read from its state's keys."""
    if not isinstance(data, dict):
        return None
    kind = (data.get("learner") or {}).get("policy") if isinstance(data.get("learner"), dict) else None
    if kind is not None:
        return kind
    st = data.get("state")
    if not isinstance(st, dict):
        return None
    return "table" if "policy_log_probs" in st else "module" if isinstance(st.get("policy"), dict) else None


def _from_data(data: dict, path: Path) -> LoadedCheckpoint:
    st, cfg = data.get("state"), data.get("config")
    if not isinstance(st, dict) or not isinstance(cfg, dict):
        raise InputError(f"{path}: field '{'state' if not isinstance(st, dict) else 'config'}': missing; "
                         f"the file is not a complete cirl-rl checkpoint: pass the checkpoint.pt a recipe wrote")
    if policy_kind(data) == "module":   # the kind before the contents: a continuous learner's checkpoint
        raise InputError(f"{path}: a SAC-CIRL checkpoint (a continuous learner: a neural actor and a reward on "
                         f"position features), not a tabular one; this command takes a checkpoint of "
                         f"recipes/sgda_cirl.py, gda_cirl.py or q_cirl.py. A SAC-CIRL checkpoint drives the "
                         f"simulated robot (recipes/robot_rollout.py checkpoint=...) or resumes "
                         f"(recipes/sac_cirl.py resume=...)")
    missing = [k for k in _STATE_KEYS if k not in st]
    if missing:
        raise InputError(f"{path}: field 'state': lacks {missing}; the file is not a complete cirl-rl checkpoint: "
                         f"pass the checkpoint.pt a recipe wrote")
    bad = [k for k in ("reward", "policy_log_probs", "Q", "w", "xi") if not isinstance(st[k], torch.Tensor)]
    if bad:
        raise InputError(f"{path}: field 'state.{bad[0]}': not a tensor; pass the checkpoint.pt a recipe wrote")
    cfg = Config.wrap(cfg)
    # the reported result: the averaged iterate when training averaged, else the last one
    averaged = bool(cfg.get("average", 0.0)) and "policy_avg_probs" in st
    world = world_from_dict(data["world"], source=f"{path}[world]") if data.get("world") is not None else None
    return LoadedCheckpoint(
        config=cfg, world=world, reward=st["reward"],
        policy=st["policy_avg_probs"] if averaged else st["policy_log_probs"].exp(),
        Q=st["Q"], w=st["w_avg"] if averaged else st["w"], xi=st["xi"], iteration=int(st["iteration"]),
        history=dict(st["history"]), expert=dict(data.get("expert", {})), state=st, source=str(path))


@dataclass
class LoadedPolicy:
    """A policy and the world it acts in. ``probs`` is ``[S, A]``."""

    world: World
    probs: torch.Tensor
    source: str


def load_policy(path: str | Path, run: int = 0) -> LoadedPolicy:
    """Load the policy of run ``run`` from a training checkpoint, or the expert of a demonstrations file."""
    path = Path(path)
    data = torch_load(path, "policy checkpoint or demonstrations file")
    fmt = data.get("format", "") if isinstance(data, dict) else ""
    fmt = fmt if isinstance(fmt, str) else ""
    if fmt.startswith("cirl_rl.demonstrations"):
        ex = data.get("expert")
        if not isinstance(ex, dict) or not isinstance(ex.get("pi"), torch.Tensor) or ex["pi"].ndim != 2 \
                or not isinstance(data.get("world"), dict):
            raise InputError(f"{path}: demonstrations file holds no expert policy (field 'expert.pi'); "
                             f"regenerate it with recipes/make_expert.py")
        probs = data["expert"]["pi"]
    elif fmt.startswith("cirl_rl.checkpoint"):
        return _from_data(data, path).policy_of(run)
    else:
        raise InputError(f"{path}: neither a cirl-rl checkpoint nor a demonstrations file (field 'format' is {fmt!r}); "
                         f"pass a checkpoint.pt or a demos.pt that cirl-rl wrote")
    world = world_from_dict(data["world"], source=f"{path}[world]")
    return LoadedPolicy(world=world, probs=probs.to(torch.float64), source=str(path))
