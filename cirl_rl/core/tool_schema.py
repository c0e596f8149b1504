"""The typed schemas of the entry points that do not train: every key, its type and its range, checked the
way the training schema (:mod:`cirl_rl.core.schema`) checks a training config.

``recipes/configs/transfer.yaml`` and ``sb3_retrain.yaml`` hold the values (documented); these classes say
what each key may be. :func:`cirl_rl.model.transfer.load_recipe_config` validates the file and the ``key=value``
overrides against them, so ``ppo.n_steps=-5``, ``train.runs=2.5`` or ``beta=nan`` is one line naming the key,
not a library's assertion after minutes of work. Nothing here imports torch.
"""

from __future__ import annotations

from dataclasses import dataclass

from .schema import _any, _bool, _mapping, _num, _pair, _section, _str, _strlist

__all__ = ["ExportConfig", "MakeExpertConfig", "RobotRolloutConfig", "SB3RetrainConfig", "TransferConfig"]


@dataclass
class _Output:
    dir: str | None = _str(None, none=True, doc="null: outputs/<recipe>/<timestamp>")
    figures: bool = _bool(True)


@dataclass
class _TrainBrief:
    max_iter: int = _num(20000, ge=1, le=10**9, integer=True)
    runs: int = _num(10, ge=1, le=10**5, integer=True)


@dataclass
class TransferConfig:
    config_name: str = _str("transfer")
    checkpoints: object = _any(None, doc="null, a checkpoint.pt, a list of them or {name: checkpoint.pt}")
    search: str = _str("outputs")
    algorithms: dict = _mapping("name: {recipe, config}")
    train: _TrainBrief = _section(_TrainBrief)
    worlds: list = _strlist([], doc="target worlds")
    solvers: list = _strlist(["entropy", "lp"], choices=("entropy", "lp"))
    beta: float | None = _num(None, gt=0, le=1e6, none=True)
    threads: int = _num(1, ge=1, le=1024, integer=True)
    output: _Output = _section(_Output)


@dataclass
class _SB3Train:
    recipe: str = _str("recipes/sgda_cirl.py")
    world: str = _str("envs/gridworld_6x6.json")
    max_iter: int = _num(20000, ge=1, le=10**9, integer=True)
    runs: int = _num(1, ge=1, le=10**5, integer=True)


@dataclass
class _Lagrange:
    eta_xi: float = _num(2.0, ge=0, le=1e6)
    xi0: float = _num(0.0, ge=0, le=1e6)
    min_episodes: int = _num(20, ge=1, le=10**7, integer=True)


@dataclass
class _PPO:
    n_steps: int = _num(1024, ge=2, le=10**8, integer=True, doc="SB3 needs n_steps * n_envs > 1")
    batch_size: int = _num(128, ge=2, le=10**8, integer=True, doc="SB3 needs a minibatch of more than 1")
    n_epochs: int = _num(10, ge=1, le=10**5, integer=True)
    learning_rate: float = _num(1e-3, gt=0, le=10)
    ent_coef: float = _num(0.01, ge=0, le=1e3)


@dataclass
class _DQN:
    learning_rate: float = _num(1e-3, gt=0, le=10)
    buffer_size: int = _num(50000, ge=1, le=10**9, integer=True)
    learning_starts: int = _num(1000, ge=0, le=10**9, integer=True)
    exploration_fraction: float = _num(0.3, ge=0, le=1)
    train_freq: int = _num(4, ge=1, le=10**7, integer=True)
    target_update_interval: int = _num(500, ge=1, le=10**9, integer=True)


@dataclass
class _SB3Output:
    dir: str | None = _str(None, none=True, doc="null: outputs/sb3_retrain/<timestamp>")


@dataclass
class SB3RetrainConfig:
    config_name: str = _str("sb3_retrain")
    reward: str | None = _str(None, none=True, doc="a checkpoint.pt or an exported reward .npz/.json")
    reward_config: str = _str("sgda_cirl_l1_nonneg")
    search: str = _str("outputs")
    train: _SB3Train = _section(_SB3Train)
    run: int = _num(0, ge=0, le=10**5, integer=True)
    world: str = _str("envs/transfer/gridworld_6x6_moved.json")
    algo: str = _str("ppo", choices=("ppo", "dqn"))
    total_timesteps: int = _num(50000, ge=1, le=10**10, integer=True)
    seed: int = _num(0, ge=0, le=2**31 - 1, integer=True)
    beta: float = _num(0.1, gt=0, le=1e6)
    max_episode_steps: int = _num(100, ge=1, le=10**7, integer=True)
    lagrange: _Lagrange = _section(_Lagrange)
    ppo: _PPO = _section(_PPO)
    dqn: _DQN = _section(_DQN)
    progress: bool = _bool(True)
    tensorboard: bool = _bool(True)
    threads: int = _num(1, ge=1, le=1024, integer=True)
    output: _SB3Output = _section(_SB3Output)


@dataclass
class MakeExpertConfig:
    world: str = _str("envs/gridworld_6x6.json")
    beta: float = _num(0.1, gt=0, le=1e6)
    gamma: float | None = _num(None, gt=0, le=0.995, none=True, doc="null: the world's")
    n: int = _num(1000, ge=1, le=10**9, integer=True)
    horizon: int = _num(100, ge=1, le=10**9, integer=True)
    seed: int = _num(0, ge=0, le=2**62, integer=True)
    out: str | None = _str(None, none=True, doc="null: outputs/expert/<world name>")
    overwrite: bool = _bool(False, doc="replace the demonstrations already in out")


@dataclass
class RobotRolloutConfig:
    """``recipes/robot_rollout.py``: ``key=value`` (``start=[7,8]``), or the old ``--flags`` (``--start 7 8``)."""
    checkpoint: str | None = _str(None, none=True, doc="a training checkpoint, or demonstrations holding an expert")
    world: str | None = _str(None, none=True, doc="null: the checkpoint's world")
    start: list | None = _pair(None, integer=True, doc="start cell [I, J]")
    start_xy: list | None = _pair(None, doc="start position [x, y], metres (continuous checkpoints)")
    out: str | None = _str(None, none=True, doc="output folder")
    overwrite: bool = _bool(False, doc="replace a previous rollout in out")
    run: int = _num(0, ge=0, le=10**5, integer=True)
    mode: str | None = _str(None, choices=("mpc", "wheels"), none=True)
    sample: bool = _bool(False)
    max_steps: int | None = _num(None, ge=1, le=10**7, integer=True, none=True)
    max_time: float | None = _num(None, gt=0, le=10**6, none=True)
    lookahead: int | None = _num(None, ge=0, le=1000, integer=True, none=True)
    yaw: float = _num(0.0, ge=-100, le=100, doc="initial heading, rad")
    seed: int = _num(0, ge=0, le=2**31 - 1, integer=True)
    drop: float = _num(0.0, ge=0, lt=1, doc="fraction of pose messages lost")
    jitter: float = _num(0.0, ge=0, le=10, doc="maximal pose delay, s")
    max_pose_age: float = _num(0.5, gt=0, le=60, doc="stale-pose limit, s")
    no_wheel_noise: bool = _bool(False)
    benign: bool = _bool(False)
    no_bag: bool = _bool(False)


@dataclass
class ExportConfig:
    """``python -m cirl_rl.export``: ``checkpoint=<path>`` (or the path alone), ``out=``, ``name=``."""
    checkpoint: str | None = _str(None, none=True, doc="a training checkpoint.pt")
    out: str | None = _str(None, none=True, doc="output folder (null: the checkpoint's)")
    name: str = _str("reward", doc="file stem")
    overwrite: bool = _bool(False, doc="replace an earlier export of the same name")
