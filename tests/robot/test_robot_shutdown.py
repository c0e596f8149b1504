"""Ctrl-C reaches the wheels: the halt goes out before the ROS context shuts down; kill -9 leaves a
readable recording marked in progress."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cirl_rl_robot.messages import Motor
from cirl_rl_robot.rollout import RolloutAgent, RolloutConfig
from cirl_rl_robot.shutdown import ShutdownHalt

from cirl_rl.model.demos import load_demonstrations

ROOT = Path(__file__).resolve().parents[2]


class FakeContext:
    """rclpy's order since Humble: the context shuts down, then the on_shutdown callbacks run."""

    def __init__(self):
        self.alive, self.callbacks = True, []

    def on_shutdown(self, cb):
        self.callbacks.append(cb)

    def shutdown(self):
        self.alive = False
        for cb in self.callbacks:
            cb()


class FakeNodePort:
    """The node's actuator: publishing fails once the context is gone, as rclpy's does."""

    def __init__(self, ctx):
        self.ctx, self.sent = ctx, []

    def send_wheels(self, motor):
        if not self.ctx.alive:
            raise RuntimeError("publisher's context is invalid")
        self.sent.append(motor)

    def send_goal(self, goal):
        pass

    def cancel_goal(self):
        if not self.ctx.alive:
            raise RuntimeError("context is invalid")
        return False

    def publish_reference(self, ref):
        pass


def _moving_agent(world, expert_pi, port, tmp_path):
    from cirl_rl_robot.messages import PoseStamped

    agent = RolloutAgent(world, expert_pi, port, RolloutConfig(mode="mpc"), t_start=0.0, out_path=tmp_path / "t.pt")
    x, y = world.cell_to_metres(7, 8)
    agent.on_pose(PoseStamped.from_xy_yaw(x, y, 0.0, 0.1), 0.1)
    agent.tick(0.1)
    assert agent.phase.value == "moving"
    return agent


def _halt(agent, port):
    def halt(why):
        now = 0.5
        if not agent.done:
            agent.interrupt(why, now)
        else:
            port.send_wheels(Motor())
    return halt


def test_rclpy_order_would_lose_the_halt_and_the_signal_handler_keeps_it(world, expert_pi, tmp_path):
    # rclpy's default: SIGINT shuts the context down, on_shutdown callbacks come after: no zero gets out
    ctx = FakeContext()
    port = FakeNodePort(ctx)
    agent = _moving_agent(world, expert_pi, port, tmp_path)
    h = ShutdownHalt(_halt(agent, port))
    ctx.on_shutdown(h.on_context_shutdown)
    ctx.shutdown()
    assert port.sent == []
    assert any("zero Motor failed" in e and "invalid" in e for _, e in agent.events)
    # ... but the recording is still finished and marked (writing it needs no context)
    rob = agent.recorder.meta  # no step yet: no file, the record is in memory (and the node's summary.json)
    assert rob["status"] == "finished" and rob["outcome"] == "interrupted" and not (tmp_path / "t.pt").exists()

    # with the node's own handler, the first SIGINT halts while the context lives, and keeps it alive
    ctx = FakeContext()
    port = FakeNodePort(ctx)
    agent = _moving_agent(world, expert_pi, port, tmp_path / "b")
    h = ShutdownHalt(_halt(agent, port))
    h.on_signal(signal.SIGINT)
    assert ctx.alive and port.sent and port.sent[-1] == Motor() and h.requested
    assert agent.done and agent.halting(0.6)  # the guard keeps the wheels at zero until the goal's end
    rob = agent.recorder.meta
    assert rob["outcome"] == "interrupted" and "SIGINT" in rob["stop"]["detail"]
    with pytest.raises(KeyboardInterrupt):  # a second Ctrl-C gives up waiting, after one more zero
        h.on_signal(signal.SIGINT)
    assert len(port.sent) >= 2


def test_install_replaces_and_restores_the_signal_handlers():
    before = signal.getsignal(signal.SIGINT)
    h = ShutdownHalt(lambda why: None)
    h.install()
    assert signal.getsignal(signal.SIGINT) == h.on_signal and signal.getsignal(signal.SIGTERM) == h.on_signal
    h.uninstall()
    assert signal.getsignal(signal.SIGINT) == before


KILL_SCRIPT = """
import sys
sys.path[:0] = [{root!r}, {robot!r}]
import numpy as np
from cirl_rl.model.world import load_world
from cirl_rl_robot.rollout import RolloutConfig
from cirl_rl_robot.sim import run_sim_rollout
world = load_world({world!r})
pi = np.zeros((world.n_states, world.n_actions)); pi[:, 2] = 1.0   # always up: many steps in free cells
import time
def slow(t, agent, robot, link):
    time.sleep(0.002)   # real time passes, so the parent can kill it mid-rollout
run_sim_rollout(world, pi, (13, 1), RolloutConfig(mode={mode!r}, max_steps=60), drop=0.2, jitter=0.1, seed=3,
                out_path={out!r}, hook=slow)
"""


@pytest.mark.parametrize("mode", ["mpc", "wheels"])
def test_after_kill_9_the_recording_is_readable_and_marked_in_progress(world, tmp_path, mode):
    out = tmp_path / "t.pt"
    code = KILL_SCRIPT.format(root=str(ROOT), robot=str(ROOT / "robot"), world=str(ROOT / "envs" / "lab_maze.json"),
                              mode=mode, out=str(out))
    p = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.time() + 60
        while time.time() < deadline:
            if out.exists():
                try:
                    if load_demonstrations(out, world).td.batch_size[1] >= 2:
                        break
                except Exception:
                    pass
            time.sleep(0.05)
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL
    d = load_demonstrations(out, world)
    rob = d.config["robot"]
    assert rob["status"] == "in_progress" and rob["outcome"] is None and rob["truncated"] is True
    T = d.td.batch_size[1]
    assert T >= 2 and bool(d.td["next", "truncated"][0, -1]) and not d.td["next", "truncated"][0, :-1].any()
    assert d.td["observation"][0, 1:].tolist() == d.td["next", "observation"][0, :-1].tolist()
