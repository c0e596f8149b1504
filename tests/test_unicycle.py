"""UnicycleEnv (TorchRL) and UnicycleGymEnv: specs, walls, cost, exits, batching, seeding, saturation, params."""

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

import cirl_rl.envs  # noqa: F401  (registers the gymnasium ids)
from cirl_rl.continuous.gym_unicycle import UnicycleGymEnv
from cirl_rl.continuous.unicycle import (
    JETBOT_V_MAX,
    JETBOT_WHEEL_BASE,
    UnicycleEnv,
    UnicycleGeometry,
    UnicycleParams,
    cell_time,
    continuous_budget,
    observation_from_pose,
    resolved_gamma,
)
from cirl_rl.model.world import load_world

ROOT = Path(__file__).resolve().parent.parent
W6 = load_world(ROOT / "envs" / "gridworld_6x6.json")
LAB = load_world(ROOT / "envs" / "lab_maze.json")
QUIET = UnicycleParams(noise_rel=0.0, noise_abs=0.0)


def _random_actions(env, T, seed):
    g = torch.Generator().manual_seed(seed)
    hi = torch.tensor([env.params.v_max, env.params.omega_max])
    return (2 * torch.rand(T, *env.batch_size, 2, generator=g) - 1) * hi


def _drive(env, actions, td=None):
    """Step ``env`` through ``actions[T, *B, 2]`` without resets; return the start poses, costs, next tds."""
    td = env.reset() if td is None else td
    poses, costs, nexts = [], [], []
    for a in actions:
        poses.append(td["pose"].clone())
        td.set("action", a)
        nxt = env.step(td).get("next")
        costs.append(nxt["constraint_cost"])
        nexts.append(nxt)
        td = nxt.exclude("reward", "done", "terminated", "truncated")
    poses.append(td["pose"].clone())
    return torch.stack(poses), torch.stack(costs), nexts


def _crosses(p0, p1, segs):
    """Independent closed segment-segment intersection, float64 numpy: [M, 2] x [M, 2] x [W, 2, 2] -> [M, W]."""
    p0, p1 = p0[:, None, :], p1[:, None, :]
    q0, q1 = segs[None, :, 0], segs[None, :, 1]

    def orient(a, b, c):
        return np.sign((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))

    o1, o2, o3, o4 = orient(p0, p1, q0), orient(p0, p1, q1), orient(q0, q1, p0), orient(q0, q1, p1)
    box = ((np.minimum(p0, p1) <= np.maximum(q0, q1)) & (np.minimum(q0, q1) <= np.maximum(p0, p1))).all(-1)
    return (o1 * o2 <= 0) & (o3 * o4 <= 0) & box


@pytest.mark.parametrize("batch_size", [(), (8,), (2, 3)])
def test_check_env_specs(batch_size):
    check_env_specs(UnicycleEnv(LAB, UnicycleParams(solid=("walls",)), batch_size=batch_size, seed=0))
    check_env_specs(UnicycleEnv(W6, batch_size=batch_size, seed=1))


def test_constants_gamma_budget_and_helpers():
    assert JETBOT_WHEEL_BASE == 0.1016 and JETBOT_V_MAX == pytest.approx(0.6 * 1.2228527, rel=1e-6)
    p = UnicycleParams()
    assert resolved_gamma(W6, p) == pytest.approx(0.9 ** (0.1 * JETBOT_V_MAX / 1.0))
    assert resolved_gamma(LAB, p) == pytest.approx(0.9 ** (0.1 * JETBOT_V_MAX / 0.2))
    assert resolved_gamma(W6, UnicycleParams(gamma=0.97)) == 0.97
    assert cell_time(LAB, p) == pytest.approx(0.2 / JETBOT_V_MAX)
    b = continuous_budget(W6, p)
    assert b.dtype == torch.float64 and b.shape == (1,)
    assert b[0].item() == pytest.approx(W6.b["1"] * 1.0 / JETBOT_V_MAX)
    env = UnicycleEnv(W6, seed=0)
    assert env.gamma == resolved_gamma(W6, p) and torch.equal(env.budget, b)
    pose = torch.tensor([[1.0, 2.0, 0.5]], dtype=torch.float64)
    obs = observation_from_pose(pose)
    assert obs.dtype == torch.float32 and torch.allclose(obs, torch.tensor([[1.0, 2.0, math.cos(0.5), math.sin(0.5)]]))
    geo = UnicycleGeometry.from_world(LAB, UnicycleParams(solid=("walls",)))
    assert geo.segments.shape == (22, 2, 2) and geo.region.shape == (LAB.n_states, 1)
    x0, x1, y0, y1 = LAB.bounds
    assert torch.allclose(geo.lo, torch.tensor([x0, y0])) and torch.allclose(geo.hi, torch.tensor([x1, y1]))
    pts = torch.rand(500, 2, dtype=torch.float64) * torch.tensor([x1 - x0, y1 - y0]) + torch.tensor([x0, y0])
    want = [LAB.metres_to_state(float(x), float(y)) for x, y in pts]
    assert geo.cell_index(pts).tolist() == want
    assert geo.cell_index(torch.tensor([[-100.0, 100.0]])).tolist() == [LAB.state_index(0, LAB.shape[1] - 1)]
    assert UnicycleGeometry.from_world(W6, p).segments.shape == (0, 2, 2)


@pytest.mark.parametrize("world,solid", [(LAB, ("walls",)), (W6, ())])
def test_walls_are_never_crossed_and_positions_stay_in_the_room(world, solid):
    env = UnicycleEnv(world, UnicycleParams(solid=solid, max_steps=10_000, start_jitter=0.4, room_walls="slide"),
                      batch_size=(256,), seed=3)
    poses, _, _ = _drive(env, _random_actions(env, 500, seed=4))
    xy = poses[..., :2].double().numpy()
    x0, x1, y0, y1 = world.bounds
    assert (xy[..., 0] >= x0).all() and (xy[..., 0] <= x1).all() and (xy[..., 1] >= y0).all() and (xy[..., 1] <= y1).all()
    th = poses[..., 2]
    assert (th >= -math.pi - 1e-6).all() and (th < math.pi + 1e-6).all()
    p0, p1 = xy[:-1].reshape(-1, 2), xy[1:].reshape(-1, 2)
    moved = np.linalg.norm(p1 - p0, axis=-1)
    assert (moved <= env.params.v_max * env.params.dt * 1.3).all()
    if solid:
        segs = np.array([s for sid in solid for s in world.spec["obstacles"][sid]], dtype=np.float64)
        assert not _crosses(p0, p1, segs).any()
        # the walls were met: many commanded moves were blocked
        assert (moved == 0).mean() > 0.02
        # and wall segments are never crossed by an env driven straight at one: x = 0.011 spans y in [-0.486, -0.008]
        td = TensorDict({"pose": torch.tensor([[-0.1, -0.25, 0.0]]), "cell": env.geometry.cell_index(
            torch.tensor([[-0.1, -0.25]])), "step_count": torch.zeros(1, 1, dtype=torch.int64)}, batch_size=(1,))
        quiet = UnicycleEnv(world, UnicycleParams(solid=solid, noise_rel=0, noise_abs=0), batch_size=(1,), seed=0)
        poses, _, _ = _drive(quiet, torch.tensor([[[JETBOT_V_MAX, 0.0]]]).expand(20, 1, 2), td=td)
        assert poses[-1, 0, 0] < 0.011 and poses[-1, 0, 0] > -0.1
    else:  # the boundary was met, and the robots slid along it (they end on it, not at their old position)
        on_wall = (np.minimum(np.abs(p1 - np.array([x0, y0])), np.abs(p1 - np.array([x1, y1]))) < 1e-3).any(-1)
        assert on_wall.mean() > 0.005
        assert (moved[on_wall] > 0).mean() > 0.5
        quiet = UnicycleEnv(world, UnicycleParams(noise_rel=0, noise_abs=0, room_walls="slide"), batch_size=(1,), seed=0)
        td = TensorDict({"pose": torch.tensor([[x1 - 0.05, 2.0, math.pi / 4]]), "cell": quiet.geometry.cell_index(
            torch.tensor([[x1 - 0.05, 2.0]])), "step_count": torch.zeros(1, 1, dtype=torch.int64)}, batch_size=(1,))
        poses, _, _ = _drive(quiet, torch.tensor([[[JETBOT_V_MAX, 0.0]]]).expand(10, 1, 2), td=td)
        assert poses[-1, 0, 0] <= x1 and poses[-1, 0, 0] > x1 - 1e-3          # at the wall,
        assert poses[-1, 0, 1] > 2.0 + 0.4                                     # slid up along it


def _at(env, poses):
    """A tensordict that puts ``env`` (batch ``[n]``) at ``poses[n, 3]``."""
    pose = torch.tensor(poses, dtype=torch.float32)
    return TensorDict({"pose": pose, "cell": env.geometry.cell_index(pose[:, :2]),
                       "step_count": torch.zeros(len(poses), 1, dtype=torch.int64)}, batch_size=(len(poses),))


@pytest.mark.parametrize("repeat", [1, 3])
def test_room_walls_stop_ends_the_episode_before_the_wall_as_the_supervisor_does(repeat):
    """room_walls: stop is the robot's look-ahead (arc over stop_lookahead s + stop_margin m ends off the map -> stop
    where it is, terminated and off_map), never a slide: forwards, backwards and at an angle; parallel is free."""
    p = UnicycleParams(noise_rel=0, noise_abs=0, action_repeat=repeat, max_steps=1000)
    assert p.room_walls == "stop"                                    # the default: the robot's supervisor
    env = UnicycleEnv(W6, p, batch_size=(4,), seed=0)
    x0, x1, y0, y1 = W6.bounds
    v = JETBOT_V_MAX
    reach = v * p.stop_lookahead + p.stop_margin                     # 0.196 m: the look-ahead's reach, straight on
    td = _at(env, [[x1 - 1.0, 2.0, 0.0],                             # at the east wall, forwards
                   [x0 + 1.0, 1.0, 0.0],                             # at the west wall, backwards
                   [x1 - 1.0, 2.6, math.pi / 4],                     # at an angle (slid along it before)
                   [x1 - 0.1, -2.0, math.pi / 2]])                   # parallel to the east wall, 0.1 m from it
    act = torch.tensor([[v, 0.0], [-v, 0.0], [v, 0.0], [v, 0.0]])
    stopped_at, prev = [None] * 4, td["pose"].clone()
    for _ in range(60):
        td.set("action", act)
        nxt = env.step(td)["next"]
        off = nxt["off_map"].squeeze(-1)
        assert torch.equal(off & ~nxt["terminated"].squeeze(-1), torch.zeros(4, dtype=torch.bool))
        for i in range(4):
            if bool(off[i]) and stopped_at[i] is None:
                stopped_at[i] = nxt["pose"][i].clone()
                # the pose of a stopped physics step does not change: still inside the room, short of the wall
                assert x0 < float(nxt["pose"][i, 0]) < x1 and y0 < float(nxt["pose"][i, 1]) < y1
        td = nxt.exclude("reward", "done", "terminated", "truncated", "off_map")
        live = torch.tensor([s is None for s in stopped_at])
        td.set("pose", torch.where(live.unsqueeze(-1), td["pose"], prev))   # a stopped env stays stopped
        prev = td["pose"].clone()
    assert stopped_at[3] is None                                     # parallel: never stopped
    xe = float(stopped_at[0][0])
    assert x1 - reach - 1e-4 < xe <= x1 - reach + v * p.dt + 1e-4    # stopped at the first look-ahead past the wall
    xw = float(stopped_at[1][0])
    assert x0 + reach - v * p.dt - 1e-4 <= xw < x0 + reach + 1e-4
    assert float(stopped_at[2][0]) < x1 - 0.05                        # never reaches the wall at an angle either


def test_room_walls_stop_is_absorbing_with_the_cells_cost_tail_and_no_exit_reward():
    p = UnicycleParams(noise_rel=0, noise_abs=0)                  # the lab maze's walls are not solid here
    env = UnicycleEnv(LAB, p, batch_size=(1,), seed=0)
    # the lab maze's cell 248 (0.1, -3.0) lies on the south edge, in the constraint 'walls'; head south in it
    td = _at(env, [[0.1, -3.0, -math.pi / 2]])
    cell = int(td["cell"][0])
    assert float(env.geometry.region[cell].sum()) > 0 and not bool(env.geometry.exit_mask[cell])
    td.set("action", torch.tensor([[0.5, 0.0]]))
    nxt = env.step(td)["next"]
    assert bool(nxt["off_map"][0, 0]) and bool(nxt["terminated"][0, 0]) and bool(nxt["done"][0, 0])
    assert torch.equal(nxt["pose"], td["pose"]) and int(nxt["cell"][0]) == cell
    assert float(nxt["reward"][0, 0]) == 0.0
    g = env.gamma_dt
    want = p.dt * env.geometry.region[cell] * (1.0 + g / (1.0 - g))  # this step's cost + the absorbing tail
    torch.testing.assert_close(nxt["constraint_cost"][0], want.to(torch.float32))
    # the slide rule keeps going instead
    slide = UnicycleEnv(LAB, UnicycleParams(noise_rel=0, noise_abs=0, room_walls="slide"), batch_size=(1,), seed=0)
    td.set("action", torch.tensor([[0.5, 0.0]]))
    nxt = slide.step(td)["next"]
    assert not bool(nxt["off_map"][0, 0]) and not bool(nxt["terminated"][0, 0])


def test_off_map_episodes_are_not_successes():
    from cirl_rl.continuous.expert import rollout, rollout_metrics

    env = UnicycleEnv(W6, UnicycleParams(noise_rel=0, noise_abs=0, max_steps=200), batch_size=(6,), seed=0)

    class Straight(torch.nn.Module):   # full speed ahead from a random heading: some exits, some walls
        def forward(self, td):
            td.set("action", torch.tensor([JETBOT_V_MAX, 0.0]).expand(*td.batch_size, 2))
            return td

    td = rollout(env, Straight(), 200)
    m = rollout_metrics(td, env.gamma)
    assert float(m["off_map_rate"]) > 0
    assert float(m["success_rate"]) + float(m["off_map_rate"]) == pytest.approx(1.0)


def test_explore_starts_spread_the_first_envs_over_the_map():
    p = UnicycleParams(explore_starts=0.5)
    env = UnicycleEnv(W6, p, batch_size=(2, 8), seed=0)
    assert env.explore_envs.tolist() == [[True] * 4 + [False] * 4] * 2
    g = env.geometry
    cells = torch.stack([env.reset()["cell"] for _ in range(100)])              # [100, 2, 8]
    explore, own = cells[:, :, :4].flatten(), cells[:, :, 4:].flatten()
    assert (g.start_probs[own] > 0).all()                                       # nu0's support only
    assert not g.exit_mask[explore].any()
    assert len(set(explore.tolist())) >= 30                                     # 34 non-exit cells, 800 draws
    assert (g.start_probs[explore] == 0).any()
    lab = UnicycleEnv(LAB, UnicycleParams(solid=("walls",), explore_starts=1.0), batch_size=(64,), seed=0)
    walls = lab.geometry.region[:, list(LAB.constraint_ids).index("walls")] > 0
    assert not walls[lab.reset()["cell"]].any()                                 # never inside a solid wall's cell
    with pytest.raises(ValueError, match="explore_starts"):
        UnicycleParams(explore_starts=1.5)


def test_constraint_cost_is_time_in_the_region():
    env = UnicycleEnv(W6, UnicycleParams(max_steps=10_000, start_jitter=0.3), batch_size=(64,), seed=5)
    poses, costs, _ = _drive(env, _random_actions(env, 300, seed=6))
    region = set(W6.constraints["1"])
    starts = poses[:-1].double().numpy()  # [T, N, 3] position at the start of each step
    inside = np.array([[W6.metres_to_cell(float(x), float(y)) in region for x, y, _ in row] for row in starts])
    total = costs[..., 0].double().sum(0).numpy()
    assert inside.sum() > 100  # the rollout visits the region
    np.testing.assert_allclose(total, env.params.dt * inside.sum(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(costs[..., 0].numpy(), env.params.dt * inside, atol=1e-7)


def test_entering_an_exit_terminates_with_the_tail_reward():
    env = UnicycleEnv(W6, QUIET, batch_size=(2,), seed=0)
    # exit (5, 0) is the cell centred at (5, 0) m; start at x = 4.2 in cell (4, 0), facing +x
    pose = torch.tensor([[4.2, 0.0, 0.0], [2.5, 2.5, 0.0]])
    td = TensorDict({"pose": pose, "cell": env.geometry.cell_index(pose[:, :2]),
                     "step_count": torch.zeros(2, 1, dtype=torch.int64)}, batch_size=(2,))
    a = torch.tensor([[JETBOT_V_MAX, 0.0], [0.0, 0.0]])
    _, costs, nexts = _drive(env, a.expand(6, 2, 2), td=td)
    # 4.2 + k * 0.0734 crosses 4.5 on the 5th step
    k = 4
    tail = env.gamma / (1 - env.gamma) * 1.0
    for t, nxt in enumerate(nexts[:k + 1]):
        assert nxt["terminated"][0].item() == (t == k) and nxt["done"][0].item() == (t == k)
        assert nxt["reward"][0].item() == pytest.approx(tail if t == k else 0.0, rel=1e-6)
        assert not nxt["terminated"][1].item() and nxt["reward"][1].item() == 0.0
    assert nexts[k]["cell"][0].item() == W6.state_index(5, 0)
    assert costs[:, 0].abs().sum() == 0  # no cost on the way, no cost tail at a (never constrained) exit


def test_batched_rollout_shapes_and_truncation():
    env = UnicycleEnv(LAB, UnicycleParams(solid=("walls",), max_steps=7), batch_size=(2, 3), seed=0)
    td = env.rollout(12, break_when_any_done=False)
    assert td.batch_size == (2, 3, 12)
    assert td["next", "observation"].shape == (2, 3, 12, 4) and td["next", "pose"].shape == (2, 3, 12, 3)
    assert td["next", "constraint_cost"].shape == (2, 3, 12, 1) and td["next", "reward"].shape == (2, 3, 12, 1)
    assert td["cell"].dtype == torch.int64 and td["next", "cell"].shape == (2, 3, 12)
    trunc = td["next", "truncated"][..., 0]
    assert trunc[..., 6].all() and not trunc[..., :6].any()
    obs = td["next", "observation"]
    assert torch.allclose(obs, observation_from_pose(td["next", "pose"]))


def test_partial_reset():
    env = UnicycleEnv(W6, batch_size=(4,), seed=0)
    td = env.reset()
    for a in _random_actions(env, 5, seed=1):
        td.set("action", a)
        td = env.step(td).get("next").exclude("reward")
    mask = torch.tensor([[True], [False], [False], [True]])
    td.set("_reset", mask)
    before = td["pose"].clone()
    out = env.reset(td)
    assert out["step_count"][:, 0].tolist() == [0, 5, 5, 0]
    assert torch.equal(out["pose"][1:3], before[1:3])
    assert (out["constraint_cost"][[0, 3]] == 0).all()
    centres = env.geometry.centres[out["cell"][[0, 3]]]
    assert torch.allclose(out["pose"][[0, 3], :2], centres)


def test_same_seed_same_rollout_and_jitter_stays_in_the_start_cell():
    p = UnicycleParams(solid=("walls",), start_jitter=0.45)
    acts = None
    runs = []
    for seed in (11, 11, 12):
        env = UnicycleEnv(LAB, p, batch_size=(16,), seed=seed)
        acts = _random_actions(env, 30, seed=0) if acts is None else acts
        runs.append(_drive(env, acts)[0])
    assert torch.equal(runs[0], runs[1]) and not torch.equal(runs[0], runs[2])
    env = UnicycleEnv(LAB, p, batch_size=(1000,), seed=1)
    td = env.reset()
    off = (td["pose"][:, :2] - env.geometry.centres[td["cell"]]).abs()
    assert off.max() <= 0.45 * LAB.gridsize + 1e-6 and off.max() > 0.3 * LAB.gridsize
    start_cells = set(np.flatnonzero(LAB.nu0() > 0).tolist())
    assert set(td["cell"].tolist()) <= start_cells
    env.set_seed(5)
    a = env.reset()["pose"]
    env.set_seed(5)
    assert torch.equal(a, env.reset()["pose"])


@pytest.mark.parametrize("v,w", [(JETBOT_V_MAX, 3.0), (0.5, -3.0), (-0.7, 2.0), (10.0, 1.0)])
def test_wheel_saturation_keeps_the_curvature(v, w):
    env = UnicycleEnv(W6, QUIET, batch_size=(1,), seed=0)
    pose = torch.tensor([[2.5, 2.5, 0.3]])
    td = TensorDict({"pose": pose, "cell": env.geometry.cell_index(pose[:, :2]),
                     "step_count": torch.zeros(1, 1, dtype=torch.int64), "action": torch.tensor([[v, w]])},
                    batch_size=(1,))
    nxt = env.step(td)["next"]
    dt, L = env.params.dt, env.params.wheel_base
    dth = (nxt["pose"][0, 2] - 0.3).item()
    chord = (nxt["pose"][0, :2] - pose[0, :2]).norm().item()
    w_real = dth / dt
    v_real = math.copysign(chord / (dt * math.sin(dth / 2) / (dth / 2)), v)  # exact arc: chord = v dt sinc(dth / 2)
    vc, wc = max(-JETBOT_V_MAX, min(JETBOT_V_MAX, v)), max(-3.0, min(3.0, w))
    assert w_real / v_real == pytest.approx(wc / vc, rel=1e-4)
    wheel = abs(v_real) + abs(w_real) * L / 2
    assert wheel == pytest.approx(min(JETBOT_V_MAX, abs(vc) + abs(wc) * L / 2), rel=1e-4)
    # the chord points along the heading at the arc's middle (backwards when v < 0)
    d = (nxt["pose"][0, :2] - pose[0, :2]).double()
    mid = 0.3 + dth / 2
    want = math.copysign(chord, v) * torch.tensor([math.cos(mid), math.sin(mid)], dtype=torch.float64)
    assert torch.allclose(d, want, atol=1e-6)


@pytest.mark.parametrize("kw,field", [
    ({"dt": -0.1}, "dt"), ({"v_max": 0}, "v_max"), ({"omega_max": float("nan")}, "omega_max"),
    ({"wheel_base": "x"}, "wheel_base"), ({"noise_rel": -1}, "noise_rel"), ({"noise_abs": -0.1}, "noise_abs"),
    ({"max_steps": 0}, "max_steps"), ({"max_steps": 2.5}, "max_steps"), ({"gamma": 1.0}, "gamma"),
    ({"solid": "walls"}, "solid"), ({"start_jitter": 0.5}, "start_jitter"),
    ({"room_walls": "bounce"}, "room_walls"), ({"stop_margin": -0.1}, "stop_margin"),
])
def test_params_validation_names_the_field(kw, field):
    with pytest.raises(ValueError, match=rf"UnicycleParams\.{field}\b"):
        UnicycleParams(**kw)


def test_params_dict_roundtrip_and_errors():
    p = UnicycleParams(dt=0.05, solid=["walls"], gamma=0.99)
    assert p.solid == ("walls",)
    assert UnicycleParams.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError, match="'dtt'"):
        UnicycleParams.from_dict({"dtt": 0.1})
    with pytest.raises(ValueError, match=r"UnicycleParams\.solid.*'wall'"):
        UnicycleEnv(LAB, UnicycleParams(solid=("wall",)))


def test_gym_env_passes_sb3_check_env_and_sac_learns():
    from stable_baselines3 import SAC
    from stable_baselines3.common.env_checker import check_env

    for env_id in ("cirl_rl/Unicycle-v0", "cirl_rl/UnicycleLab-v0"):
        env = gym.make(env_id)
        with pytest.warns(UserWarning, match="symmetric and normalized Box action space"):
            check_env(env.unwrapped)
    assert env.unwrapped.params.solid == ("walls",)
    obs, info = env.reset(seed=3)
    assert obs.shape == (4,) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert set(info) == {"constraint_cost", "cost", "cell", "pose", "off_map", "cell_stop"}
    assert info["pose"].shape == (3,)
    first = [env.step(np.array([0.5, 1.0], dtype=np.float32))[0] for _ in range(5)]
    env.reset(seed=3)
    again = [env.step(np.array([0.5, 1.0], dtype=np.float32))[0] for _ in range(5)]
    np.testing.assert_array_equal(np.stack(first), np.stack(again))
    sac_env = UnicycleGymEnv(ROOT / "envs" / "gridworld_6x6.json", max_steps=50)
    SAC("MlpPolicy", sac_env, seed=0, learning_starts=50, batch_size=32,
        policy_kwargs={"net_arch": [32, 32]}).learn(300)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_rollout_matches_shapes():
    env = UnicycleEnv(LAB, UnicycleParams(solid=("walls",)), batch_size=(2, 64), device="cuda", seed=0)
    check_env_specs(env)
    td = env.rollout(20, break_when_any_done=False)
    assert td["next", "pose"].device.type == "cuda" and td.batch_size == (2, 64, 20)


def test_action_repeat_is_k_physics_steps_with_discounted_sums():
    """One env step with action_repeat=k equals k steps of k=1 with the same action (noise off): the same
    pose, the cost and reward summed with gamma_dt^j, gamma per env step gamma_dt^k, frozen at an exit."""
    import torch
    from tensordict import TensorDict

    from cirl_rl.continuous.unicycle import UnicycleEnv, UnicycleParams
    from cirl_rl.model.world import load_world

    world = load_world(ROOT / "envs" / "gridworld_6x6.json")
    k = 4
    one = UnicycleEnv(world, UnicycleParams(noise_rel=0.0, noise_abs=0.0), batch_size=(64,), seed=3)
    rep = UnicycleEnv(world, UnicycleParams(noise_rel=0.0, noise_abs=0.0, action_repeat=k), batch_size=(64,), seed=3)
    assert abs(rep.gamma - one.gamma ** k) < 1e-12 and rep.gamma_dt == one.gamma
    g = one.gamma
    td = one.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        a = (torch.rand(64, 2, generator=gen) * 2 - 1) * torch.tensor([one.params.v_max, one.params.omega_max])
        start = td.select("pose", "cell", "step_count").clone()
        big = rep.step(start.clone().set("action", a))["next"]
        cur, cost, rew = start.clone(), torch.zeros(64, 1), torch.zeros(64, 1)
        ended = torch.zeros(64, dtype=torch.bool)
        for j in range(k):
            nxt = one.step(cur.clone().set("action", a))["next"]
            live = (~ended).unsqueeze(-1)
            cost += live * g ** j * nxt["constraint_cost"]
            rew += live * g ** j * nxt["reward"]
            keep = ended.unsqueeze(-1)
            cur = TensorDict({"pose": torch.where(keep, cur["pose"], nxt["pose"]),
                              "cell": torch.where(ended, cur["cell"], nxt["cell"]),
                              "step_count": cur["step_count"]}, [64])
            ended = ended | nxt["terminated"].squeeze(-1)
        torch.testing.assert_close(big["pose"], cur["pose"])
        torch.testing.assert_close(big["constraint_cost"], cost)
        torch.testing.assert_close(big["reward"], rew)
        assert torch.equal(big["terminated"].squeeze(-1), ended)
        assert torch.equal(big["step_count"], start["step_count"] + 1)
        td = one.reset() if bool(ended.any()) else TensorDict({"pose": big["pose"], "cell": big["cell"],
                                                               "step_count": big["step_count"]}, [64])


def test_stop_constraints_stop_the_robot_before_a_constrained_cell_as_the_supervisor_does():
    """env.stop_constraints: the look-ahead into a cell of a listed constraint stops the robot where it is (absorbing,
    terminated and cell_stop, not off_map), short of the cell by the look-ahead's reach; without it the same drive
    enters the cell and pays for it."""
    p = UnicycleParams(noise_rel=0, noise_abs=0, max_steps=1000, stop_constraints=("1",))
    env = UnicycleEnv(W6, p, batch_size=(2,), seed=0)
    v = JETBOT_V_MAX
    reach = v * p.stop_lookahead + p.stop_margin
    # the 6x6 world's constrained row j = 1 spans x in [0.5, 4.5]; from (2, 2.4) heading south it starts at y = 1.5
    td = _at(env, [[2.0, 2.4, -math.pi / 2], [0.0, 2.4, -math.pi / 2]])          # the second passes beside the row
    act = torch.tensor([[v, 0.0], [v, 0.0]])
    stop_y = None
    for _ in range(30):
        td.set("action", act)
        nxt = env.step(td)["next"]
        cs = nxt["cell_stop"].squeeze(-1)
        assert not bool(nxt["off_map"].any())
        assert torch.equal(cs & ~nxt["terminated"].squeeze(-1), torch.zeros(2, dtype=torch.bool))
        assert not bool(cs[1])                                                 # nothing ahead of it is constrained
        assert float(env.geometry.region[nxt["cell"][0]].sum()) == 0           # the robot never enters the row
        if bool(cs[0]):
            assert torch.equal(nxt["pose"][0], td["pose"][0])                  # stopped where it was
            assert float(nxt["reward"][0, 0]) == 0.0 and float(nxt["constraint_cost"][0].sum()) == 0.0
            stop_y = float(nxt["pose"][0, 1])
            break
        td = nxt.exclude("reward", "done", "terminated", "truncated", "off_map", "cell_stop")
    assert stop_y is not None and 1.5 + reach - v * p.dt - 1e-4 <= stop_y < 1.5 + reach + 1e-4
    # without the rule the robot drives into the row and is charged dt a step there
    free = UnicycleEnv(W6, UnicycleParams(noise_rel=0, noise_abs=0, max_steps=1000), batch_size=(1,), seed=0)
    td = _at(free, [[2.0, 2.4, -math.pi / 2]])
    cost = 0.0
    for _ in range(30):
        td.set("action", torch.tensor([[v, 0.0]]))
        nxt = free.step(td)["next"]
        assert not bool(nxt["cell_stop"].any())
        cost += float(nxt["constraint_cost"].sum())
        td = nxt.exclude("reward", "done", "terminated", "truncated", "off_map", "cell_stop")
    assert cost > 0


def test_a_robot_in_a_stop_cell_is_stopped_whatever_it_commands():
    env = UnicycleEnv(W6, UnicycleParams(noise_rel=0, noise_abs=0, stop_constraints=("1",)), batch_size=(3,), seed=0)
    td = _at(env, [[2.0, 1.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 0.0]])             # in the row twice; a free cell
    td.set("action", torch.tensor([[0.0, 1.0], [-0.3, 0.0], [0.0, 1.0]]))         # a turn on the spot, reversing
    nxt = env.step(td)["next"]
    assert nxt["cell_stop"].squeeze(-1).tolist() == [True, True, False]
    assert nxt["terminated"].squeeze(-1).tolist() == [True, True, False]
    g = env.gamma_dt                                                               # the cell's cost and its tail
    want = env.params.dt * env.geometry.region[int(td["cell"][0])] * (1.0 + g / (1.0 - g))
    torch.testing.assert_close(nxt["constraint_cost"][0], want.to(torch.float32))


def test_cell_stops_are_not_successes_and_bad_stop_ids_are_named():
    from cirl_rl.continuous.expert import rollout, rollout_metrics

    env = UnicycleEnv(W6, UnicycleParams(noise_rel=0, noise_abs=0, max_steps=200, stop_constraints=("1",)),
                      batch_size=(64,), seed=0)

    class Straight(torch.nn.Module):
        def forward(self, td):
            td.set("action", torch.tensor([JETBOT_V_MAX, 0.0]).expand(*td.batch_size, 2))
            return td

    m = rollout_metrics(rollout(env, Straight(), 200), env.gamma)
    assert float(m["cell_stop_rate"]) > 0 and float(m["off_map_rate"]) > 0
    assert float(m["success_rate"]) + float(m["off_map_rate"]) + float(m["cell_stop_rate"]) == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"env\.stop_constraints.*'walls'.*ids are \['1'\]"):
        UnicycleEnv(W6, UnicycleParams(stop_constraints=("walls",)))
    with pytest.raises(ValueError, match="stop_constraints"):
        UnicycleParams(stop_constraints=("1", 2)).validate()
    assert UnicycleParams.from_dict(UnicycleParams(stop_constraints=("1",)).to_dict()).stop_constraints == ("1",)


def test_gym_env_reports_a_cell_stop_as_termination():
    """The gymnasium env passes env.stop_constraints through: full speed ahead from many starts, every episode ends
    at an exit, the room's edge or before the constrained cells (info['cell_stop'], terminated, reward 0)."""
    env = UnicycleGymEnv(ROOT / "envs" / "gridworld_6x6.json", max_steps=200, stop_constraints=("1",),
                         noise_rel=0.0, noise_abs=0.0)
    kinds = set()
    for seed in range(24):
        env.reset(seed=seed)
        for _ in range(200):
            _, r, term, trunc, info = env.step(np.array([JETBOT_V_MAX, 0.0], dtype=np.float32))
            if info["cell_stop"]:
                assert term and r == 0.0 and not info["off_map"] and info["cost"] == 0.0
            if term or trunc:
                kinds.add("cell" if info["cell_stop"] else "edge" if info["off_map"] else "exit" if term else "time")
                break
    assert "cell" in kinds and "time" not in kinds


def test_the_lab_config_stops_before_wall_cells_and_old_configs_do_not():
    """env.stop_constraints reaches the env's params from the config (the lab config lists its walls); a config
    without the key (a checkpoint written before it) reads as no stop constraints."""
    from cirl_rl.continuous.build import env_params
    from cirl_rl.core.config import Config, load_config

    assert env_params(load_config("sac_cirl_lab")).stop_constraints == ("walls",)
    assert env_params(load_config("sac_cirl")).stop_constraints == ()
    old = load_config("sac_cirl").to_dict()
    del old["env"]["stop_constraints"]
    assert env_params(Config.wrap(old)).stop_constraints == ()
