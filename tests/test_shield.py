"""The stop shield (continuous/shield.py, env.shield): a twist the supervisor would stop is slowed before it stops."""

import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from cirl_rl.continuous.shield import SHIELD_SCALES, shield_twist
from cirl_rl.continuous.unicycle import JETBOT_V_MAX, UnicycleEnv, UnicycleParams
from cirl_rl.model.world import load_world

ROOT = Path(__file__).resolve().parent.parent
W6 = load_world(ROOT / "envs" / "gridworld_6x6.json")  # constraint '1' on (1..4, 1) and (2..3, 3)


def _at(env, poses):
    pose = torch.tensor(poses, dtype=torch.float32)
    return TensorDict({"pose": pose, "cell": env.geometry.cell_index(pose[:, :2]),
                       "step_count": torch.zeros(len(poses), 1, dtype=torch.int64)}, batch_size=(len(poses),))


def test_shield_takes_the_first_allowed_scale_of_the_given_speed():
    # each row is stopped above its own speed limit; the last one at any speed, a turn on the spot included
    limit = torch.tensor([1.0, 0.4, 0.2, 0.1, -1.0])
    calls = []

    def stopped(a):
        calls.append(a.clone())
        return a[:, 0] > limit

    act = torch.tensor([[0.6, 0.7]] * 5)
    out = shield_twist(act, stopped)
    assert SHIELD_SCALES == (1.0, 0.5, 0.25, 0.0)
    torch.testing.assert_close(out[:, 0], torch.tensor([0.6, 0.3, 0.15, 0.0, 0.0]))
    torch.testing.assert_close(out[:, 1], act[:, 1])                       # omega kept
    assert len(calls) == 3                                                 # the last scale is not asked
    # nothing stopped: the action itself, after one question
    calls.clear()
    limit = torch.full((5,), 1.0)
    assert torch.equal(shield_twist(act, stopped), act) and len(calls) == 1
    # reversing is slowed the same way
    out = shield_twist(torch.tensor([[-0.6, 0.0]]), lambda a: a[:, 0] < -0.2)
    torch.testing.assert_close(out, torch.tensor([[-0.15, 0.0]]))


@pytest.mark.parametrize("repeat", [1, 2])
def test_the_shielded_env_halts_before_a_stop_cell_instead_of_ending_there(repeat):
    """Driving straight at a stop cell: without the shield the episode ends in a cell_stop; with it the robot slows,
    halts short of the cell, never enters it and is never stopped; a turn rate is kept, so it turns away."""
    kw = dict(noise_rel=0, noise_abs=0, max_steps=1000, stop_constraints=("1",), action_repeat=repeat)
    v = JETBOT_V_MAX
    for shield in (False, True):
        env = UnicycleEnv(W6, UnicycleParams(shield=shield, **kw), batch_size=(2,), seed=0)
        # (2, 2.4) heading south: the constrained row j = 1 starts at y = 1.5; the second robot also turns
        td = _at(env, [[2.0, 2.4, -math.pi / 2], [2.0, 2.4, -math.pi / 2]])
        act = torch.tensor([[v, 0.0], [v, 1.0]])
        stops, ys = 0, []
        for _ in range(40):
            td.set("action", act)
            nxt = env.step(td)["next"]
            assert float(env.geometry.region[nxt["cell"]].sum()) == 0             # never inside the row
            stops += int(nxt["cell_stop"].sum())
            if bool(nxt["done"].any()):
                break
            ys.append(float(nxt["pose"][0, 1]))
            td = nxt.exclude("reward", "done", "terminated", "truncated", "off_map", "cell_stop")
        if not shield:
            assert stops >= 1
            continue
        assert stops == 0 and len(ys) == 40
        reach = v * env.params.stop_lookahead + env.params.stop_margin
        assert 1.5 < ys[-1] < 1.5 + reach and ys[-1] == ys[-2]                   # halted before the look-ahead's reach
        assert abs(float(nxt["pose"][1, 2]) + math.pi / 2) > 0.5                 # the turning one turned away


def test_the_shield_is_off_without_a_stop_rule_and_keeps_the_edge():
    torch.manual_seed(0)
    act = (2 * torch.rand(25, 16, 2) - 1) * torch.tensor([JETBOT_V_MAX, 3.0])
    outs = []
    for shield in (False, True):
        env = UnicycleEnv(W6, UnicycleParams(room_walls="slide", shield=shield), batch_size=(16,), seed=3)
        td, poses = env.reset(), []
        for a in act:
            td.set("action", a)
            td = env.step(td)["next"].exclude("reward", "done", "terminated", "truncated", "off_map", "cell_stop")
            poses.append(td["pose"])
        outs.append(torch.stack(poses))
    assert torch.equal(outs[0], outs[1])                                  # slide, no stop cells: nothing to shield
    # the room's edge (room_walls: stop): heading -x at the edge, the shielded robot turns on the spot, no off_map
    env = UnicycleEnv(W6, UnicycleParams(noise_rel=0, noise_abs=0, shield=True), batch_size=(1,), seed=0)
    td = _at(env, [[-0.45, 4.0, math.pi]])              # 5 cm from the edge
    td.set("action", torch.tensor([[JETBOT_V_MAX, 0.5]]))
    nxt = env.step(td)["next"]
    assert not bool(nxt["off_map"].any()) and not bool(nxt["done"].any())
    assert float(nxt["pose"][0, 0]) == pytest.approx(-0.45, abs=1e-6)             # did not move, turned
    assert float(nxt["pose"][0, 2]) != pytest.approx(math.pi)


def test_shield_is_a_config_key_and_a_checked_field():
    from cirl_rl.continuous.build import env_params, training_env_params
    from cirl_rl.core.config import ConfigError, load_config

    assert env_params(load_config("sac_cirl")).shield is False
    for value, evaluation, training in (("deploy", True, False), ("all", True, True)):
        cfg = load_config("sac_cirl", [f"env.shield={value}"])
        assert env_params(cfg).shield is evaluation
        assert training_env_params(cfg).shield is training
    assert load_config("sac_cirl_lab").env.shield == "deploy"
    for bad in ("yes", "train"):        # yes reads as a YAML bool
        with pytest.raises(ConfigError, match=r"env\.shield.*\['all', 'deploy'\]"):
            load_config("sac_cirl", [f"env.shield={bad}"])
    with pytest.raises(ValueError, match="shield"):
        UnicycleParams(shield="yes")
    assert UnicycleParams.from_dict(UnicycleParams(shield=True).to_dict()).shield is True
