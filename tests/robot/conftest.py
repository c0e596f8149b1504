"""Fixtures of the robot-layer tests: the lab maze, a wall-avoiding expert, an expert file.

``robot/`` (the ament package holding ``cirl_rl_robot``) and the repository root go on
``sys.path`` so that the tests run from a plain checkout, as ``colcon test`` would run them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
for p in (ROOT, ROOT / "robot"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

LAB = ROOT / "envs" / "lab_maze.json"


@pytest.fixture(scope="session")
def world():
    from cirl_rl.model.world import load_world

    return load_world(LAB)


@pytest.fixture(scope="session")
def expert_pi(world):
    """Soft-optimal policy of the reward minus 10 x the wall cost (beta 0.01): greedy-ish, wall-avoiding."""
    from cirl_rl.model.cmdp import TabularCMDP
    from cirl_rl.model.exact import soft_value_iteration

    cmdp = TabularCMDP.from_world(world)
    return soft_value_iteration(cmdp.P, cmdp.r - cmdp.Psi.sum(-1) * 10.0, cmdp.gamma, beta=0.01).pi


@pytest.fixture(scope="session")
def expert_file(tmp_path_factory, world, expert_pi):
    """A demonstrations file holding the expert (``load_policy`` reads its ``expert.pi``)."""
    from cirl_rl_robot.sim import run_sim_rollout

    from cirl_rl.model.demos import save_demonstrations

    path = tmp_path_factory.mktemp("expert") / "expert.pt"
    res = run_sim_rollout(world, expert_pi, (13, 15))
    save_demonstrations(path, res.agent.recorder.to_tensordict(), world, config={"beta": 0.01, "penalty": 10.0},
                        expert={"pi": expert_pi})
    return path


@pytest.fixture(scope="session")
def greedy_path():
    """``greedy_path(world, pi, start)``: the noise-free greedy path of ``pi`` in the CMDP."""
    return _greedy_cell_path


def _greedy_cell_path(world, pi, start, max_steps=200):
    """The noise-free greedy path of ``pi`` from ``start`` in the CMDP (``World.move``), to an exit."""
    exits = world.exit_mask()
    s = world.state_index(*start)
    path = [s]
    for _ in range(max_steps):
        if exits[s]:
            break
        s = world.move(s, int(pi[s].argmax()))
        path.append(s)
    return path
