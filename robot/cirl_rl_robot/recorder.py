"""Recording robot transitions into the simulator's TensorDict layout, saved atomically.

A rollout file is a demonstrations file (:func:`cirl_rl.model.demos.save_demonstrations`), so
``load_demonstrations(path, world)`` reads it and a training recipe takes it as ``demos=``. Its
TensorDict has batch ``[1, T]`` (one episode, ``T`` recorded transitions) with the keys and
semantics of the simulator (``cirl_rl.tabular.env.TabularEnv`` rolled out with
``positions=True``, i.e. what ``TabularCollector`` yields), so robot and simulated batches
concatenate:

===================================  ======================  ==========================================
key                                  dtype, shape            meaning
===================================  ======================  ==========================================
``observation``                      int64 ``[1, T]``        ``s_t``, the cell of the pose at decision
``action``                           int64 ``[1, T]``        ``a_t`` sent to the robot
``step_count``                       int64 ``[1, T, 1]``     ``t`` (episodes start at 0)
``position``                         float32 ``[1, T, 2]``   measured ``(x, y)`` at decision, metres
``constraint_cost``                  float32 ``[1, T, K]``   the previous step's cost (0 at ``t = 0``)
``done``/``terminated``/``truncated``  bool ``[1, T, 1]``    all False (TorchRL's carrier after reset)
``mask``                             bool ``[1, T]``         True (padding after merging is False)
``("next", "observation")``          int64 ``[1, T]``        ``s_{t+1}``, the cell of the pose after the move
``("next", "position")``             float32 ``[1, T, 2]``   measured ``(x, y)`` after the move
``("next", "constraint_cost")``      float32 ``[1, T, K]``   ``Psi(s_t, a_t)`` (+ exit tail)
``("next", "reward")``               float32 ``[1, T, 1]``   the world file's ``r(s_t, a_t)`` (+ exit tail)
``("next", "terminated")``           bool ``[1, T, 1]``      ``s_{t+1}`` is an exit
``("next", "truncated")``            bool ``[1, T, 1]``      last step of an episode that ended otherwise
``("next", "done")``                 bool ``[1, T, 1]``      terminated or truncated
``("next", "step_count")``           int64 ``[1, T, 1]``     ``t + 1``
===================================  ======================  ==========================================

The exit tail is the simulator's (§3.4.3): the transition that enters an exit ``e`` also carries
``gamma / (1 - gamma) * mean_a r(e, a)`` (and the same for ``Psi``), the discounted value of
staying in the absorbing exit. The reward is not measured on the robot; it is the world's design
reward, there so that the layouts match (inverse RL does not read it).

The file's ``config["robot"]`` holds the rollout's metadata: ``status`` (``"in_progress"`` while
the rollout runs, ``"finished"`` after), ``outcome`` (``exit``, ``step_limit``, ``stopped``,
``interrupted``), ``truncated``, the ``stop`` event (reason, detail, time, cell, position), the
dense pose ``trace`` ``[[t, x, y, yaw], ...]`` and whatever the caller adds.

The file is rewritten after every transition, atomically (a temporary file, then
``os.replace``): it is always either the previous complete version or the new one, and while
the rollout runs its last transition is flagged truncated, so a process killed mid-rollout
leaves a valid, truncated trajectory with everything recorded up to then.
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tensordict import TensorDict

from cirl_rl.model.bag_demos import episode_tensordict, exit_tails
from cirl_rl.model.demos import save_demonstrations
from cirl_rl.model.world import World

__all__ = ["QueuedSaves", "SaveQueue", "TrajectoryRecorder", "Transition", "exit_tails", "remove_leftovers", "transitions_to_tensordict"]


@dataclass(frozen=True)
class Transition:
    """One recorded step ``(s, a, s', terminated)`` with its measured positions and times."""

    s: int
    a: int
    s2: int
    terminated: bool
    position: tuple[float, float]
    next_position: tuple[float, float]
    t_start: float
    t_end: float


def transitions_to_tensordict(world: World, steps: list[Transition], truncated: bool) -> TensorDict:
    """``[1, T]`` TensorDict of ``steps`` (module docstring); ``truncated`` flags the last step if not terminated.

    The layout is :func:`cirl_rl.model.bag_demos.episode_tensordict`'s, shared with demonstrations read from bags.
    """
    return episode_tensordict(world, [st.s for st in steps], [st.a for st in steps], [st.s2 for st in steps],
                              [st.position for st in steps], [st.next_position for st in steps],
                              [st.terminated for st in steps], truncated)


def remove_leftovers(path: str | Path) -> list[str]:
    """Delete the temporary files an interrupted atomic save of ``path`` left (``.<name>.*.tmp``).

    ``cirl_rl.core.io.atomic_write`` writes ``.<name>.<random>.tmp`` beside the file and renames it; a
    process killed in between leaves it behind. A new recording of the same file removes them.
    Returns the names removed.
    """
    path = Path(path)
    if not path.parent.is_dir():
        return []
    gone = []
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            tmp.unlink()
            gone.append(tmp.name)
        except OSError:
            pass
    return gone


class SaveQueue:
    """Runs each save at once, or, after :meth:`start_background`, one at a time in a worker thread.

    The rclpy node saves in the background: a save (``torch.save`` and ``fsync``) held its executor for
    more than the watchdog's 0.25 s, so the heartbeat went silent and the Jetbot's watchdog stopped the
    robot. The snapshot is taken by the caller; only the writing moves. :meth:`flush` waits for them all.
    """

    def __init__(self):
        self._pool: ThreadPoolExecutor | None = None
        self._pending: list[Future] = []
        self.saves = 0
        self.errors: list[str] = []

    def start_background(self) -> None:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cirl-save")

    def run(self, fn) -> None:
        if self._pool is None:
            fn()
            return
        self._pending = [f for f in self._pending if not f.done()]
        self._pending.append(self._pool.submit(fn))

    def submit(self, write) -> Path | None:
        """Run ``write()`` (returns the path written) as :meth:`run` does, counting it in ``saves`` or, when it
        raises, in ``errors`` (a full disk must not crash the robot mid-move: the previous file stays). Returns
        the path when the write ran at once."""
        done: list[Path] = []

        def job() -> None:
            try:
                done.append(write())
            except Exception as e:
                self.errors.append(f"{type(e).__name__}: {e}")
                return
            self.saves += 1

        self.run(job)
        return done[0] if done else None

    def flush(self, timeout: float = 60.0) -> None:
        for f in self._pending:
            f.result(timeout=timeout)
        self._pending.clear()


class QueuedSaves:
    """``saves`` and ``save_errors`` of a recorder that writes through ``self.writes`` (a :class:`SaveQueue`)."""

    writes: SaveQueue

    @property
    def saves(self) -> int:
        return self.writes.saves

    @property
    def save_errors(self) -> list[str]:
        return self.writes.errors


class TrajectoryRecorder(QueuedSaves):
    """Collects the transitions of one robot episode and saves them atomically.

    Args:
        world: the world the states index.
        path: the file to (re)write after every transition; None: keep in memory only.
        meta: JSON-able metadata, stored under ``config["robot"]``.
        trace_every: keep every n-th pose of the dense pose trace.
    """

    def __init__(self, world: World, path: str | Path | None = None, meta: dict[str, Any] | None = None,
                 trace_every: int = 1):
        self.world = world
        self.path = None if path is None else Path(path)
        self.removed_leftovers = [] if self.path is None else remove_leftovers(self.path)
        self.meta: dict[str, Any] = {"status": "in_progress", "outcome": None, "truncated": True, "stop": None,
                                     "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **(meta or {})}
        self.steps: list[Transition] = []
        self.trace: list[list[float]] = []
        self.trace_every = max(1, int(trace_every))
        self._n_pose = 0
        self.writes = SaveQueue()

    # ------------------------------------------------------------------ recording
    @property
    def finished(self) -> bool:
        return self.meta["status"] == "finished"

    def add_pose(self, t: float, x: float, y: float, yaw: float) -> None:
        self._n_pose += 1
        if (self._n_pose - 1) % self.trace_every == 0:
            self.trace.append([float(t), float(x), float(y), float(yaw)])

    def record(self, step: Transition) -> None:
        if self.finished:
            raise RuntimeError("TrajectoryRecorder.record: the episode is finished; start a new recorder")
        self.steps.append(step)
        self.save()

    def finish(self, outcome: str, stop: dict | None = None, **extra: Any) -> None:
        """Close the episode. Outcomes other than ``exit`` make it truncated."""
        terminated = bool(self.steps) and self.steps[-1].terminated
        self.meta.update(status="finished", outcome=outcome, stop=stop, truncated=not terminated,
                         finished_at=time.strftime("%Y-%m-%dT%H:%M:%S%z"), **extra)
        self.save()

    # ------------------------------------------------------------------ output
    @property
    def truncated(self) -> bool:
        return bool(self.meta["truncated"])

    def to_tensordict(self) -> TensorDict:
        return transitions_to_tensordict(self.world, self.steps, truncated=self.truncated)

    def config(self) -> dict[str, Any]:
        meta = dict(self.meta, n_steps=len(self.steps), trace=list(self.trace),
                    times=[[st.t_start, st.t_end] for st in self.steps])
        return {"source": "robot", "gamma": self.world.gamma, "robot": meta}

    def save(self, path: str | Path | None = None) -> Path | None:
        """Write the file atomically (no-op without a path or without a step). A failed write keeps the previous
        file."""
        path = self.path if path is None else Path(path)
        if path is None or not self.steps:  # no step: nothing a loader could read (a [1, 0] file); no file
            return None
        td, cfg = self.to_tensordict(), self.config()  # the snapshot, now; the writing may run in the background
        return self.writes.submit(lambda: save_demonstrations(path, td, self.world, config=cfg))

    def states(self) -> np.ndarray:
        """``[T + 1]`` the visited states ``s_0, ..., s_T``."""
        if not self.steps:
            return np.zeros(0, dtype=np.int64)
        return np.array([st.s for st in self.steps] + [self.steps[-1].s2], dtype=np.int64)
