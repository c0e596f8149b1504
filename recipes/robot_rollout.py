"""Roll a checkpoint's policy out on the simulated Jetbot in the lab maze.

    python recipes/robot_rollout.py --checkpoint runs/x/checkpoint.pt --world envs/lab_maze.json \
        --start 7 8 --out runs/robot_sim

Writes into ``--out``: ``trajectory.pt`` (a demonstrations file in the simulator's TensorDict
layout, rewritten atomically after every step), ``bag/`` (the rollout as a ROS 2 bag: pose, Motor,
goals, safety events), ``path.png`` (the path over the maze), ``summary.json`` (outcome, stop
reason, cells, ``max_travel_after_stop_m``, ``entered_constrained_cells``) and ``config.json``
(the resolved options). The simulated stack is the lab's (an MPC server that rejects cancels, no
motor watchdog, the identified wheels); ``--benign`` gives the well-behaved one.
``--drop 0.2 --jitter 0.1`` injects the pose faults of the robustness test. The same policy runs
on the real robots through the ROS 2 node (docs/robot.md).

A continuous checkpoint (``recipes/sac_cirl.py``) is detected and runs in wheel mode: the actor's
``(v, omega)`` goes to the wheels every tick under the same safety supervisor, with a look-ahead that
stops the robot before it enters a constrained cell (``cirl_rl_robot/continuous.py``)::

    python recipes/robot_rollout.py --checkpoint runs/sac/checkpoint.pt --start 0 0 --yaw 1.57 --out runs/c

``--start I J`` puts it at a cell centre, ``--start-xy X Y`` anywhere (metres); ``--max-steps`` counts
ticks (default 600, 60 s) and ``--max-time`` seconds. ``--mode mpc`` and ``--sample`` are tabular only.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "robot"):  # run from a checkout without installing anything
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from cirl_rl_robot.bag import RolloutBag
from cirl_rl_robot.display import plot_rollout
from cirl_rl_robot.geometry import MoveTiming
from cirl_rl_robot.policy import load_robot_policy
from cirl_rl_robot.rollout import RolloutConfig
from cirl_rl_robot.safety import SafetyConfig
from cirl_rl_robot.sim import SimModel, WheelNoise, run_sim_rollout

from cirl_rl.core.config import ConfigError
from cirl_rl.core.io import atomic_write_json
from cirl_rl.model.world import load_world


def parse(argv=None) -> SimpleNamespace:
    """The options (:class:`cirl_rl.core.tool_schema.RobotRolloutConfig`) as ``key=value`` or the ``--flags`` above,
    checked for type and range; ``checkpoint`` and ``out`` are required, the start is a cell or a position."""
    from cirl_rl.core.cli import parse_tool_args
    from cirl_rl.core.tool_schema import RobotRolloutConfig

    cfg = parse_tool_args(list(sys.argv[1:] if argv is None else argv), RobotRolloutConfig, tool="robot_rollout")
    for key in ("checkpoint", "out"):
        if cfg[key] is None:
            raise ConfigError(f"robot_rollout: config key '{key}' is required: give {key}=<path> (or --{key} <path>)")
    if (cfg["start"] is None) == (cfg["start_xy"] is None):
        raise ConfigError("robot_rollout: give the start as start=[I,J] (--start I J, a cell) or start_xy=[X,Y] "
                          "(--start-xy X Y, metres, continuous checkpoints)")
    a = SimpleNamespace(**cfg)
    a.checkpoint, a.out = Path(a.checkpoint), Path(a.out)
    a.world = None if a.world is None else Path(a.world)
    _check_out(a.out, a.overwrite)
    return a


def _check_out(out: Path, overwrite: bool) -> None:
    """``out`` is a folder that holds no earlier rollout, unless ``overwrite``."""
    from cirl_rl.core.io import check_output_dir

    check_output_dir(out, "out")
    done = [n for n in ("summary.json", "trajectory.pt", "config.json") if (out / n).exists()]
    if done and not overwrite:
        raise ConfigError(f"config key 'out': {out} already holds a rollout ({', '.join(done)}); choose another "
                          f"out=, or add overwrite=true to replace it")


def check_start_cell(world, cell: tuple[int, int], how: str) -> None:
    """A start on a constrained cell (a wall of the lab maze) or on an exit is refused, naming which: an exit is
    absorbing (nothing to drive), and a constrained start pays the cost before the policy acts."""
    i, j = cell
    if not (0 <= i < world.shape[0] and 0 <= j < world.shape[1]):
        raise ConfigError(f"{how} lies outside the {world.shape[0]}x{world.shape[1]} grid of {world.source}; give a "
                          f"cell I in [0, {world.shape[0]}), J in [0, {world.shape[1]})")
    s = world.state_index(i, j)
    if world.exit_mask()[s]:
        raise ConfigError(f"{how} is on an exit, cell ({i}, {j}) of {world.source}; exits are absorbing, start on a "
                          f"free cell")
    hit = [k for k, on in zip(world.constraint_ids, world.constraint_masks()[s]) if on]
    if hit:
        raise ConfigError(f"{how} is on cell ({i}, {j}), constrained by {hit} in {world.source}; start on a free "
                          f"cell")


def check_start_xy(world, x: float, y: float, how: str) -> None:
    """A start position: on the map, and in no constrained or exit cell, nor on the edge of one (a point on a
    cell boundary touches every cell around it)."""
    import math

    x0, x1, y0, y1 = world.bounds
    if world.metres_to_cell(x, y) is None:
        raise ConfigError(f"{how} lies off the map of {world.source}: x in [{x0:g}, {x1:g}], y in [{y0:g}, {y1:g}] m")
    g, eps = world.gridsize, 1e-9 * world.gridsize
    fi, fj = (x - world.origin[0]) / g + 0.5, (y - world.origin[1]) / g + 0.5
    cis = {math.floor(fi + d) for d in (-eps, eps)}
    cjs = {math.floor(fj + d) for d in (-eps, eps)}
    for i in sorted(cis):
        for j in sorted(cjs):
            if 0 <= i < world.shape[0] and 0 <= j < world.shape[1]:
                check_start_cell(world, (i, j), how + (f" (it touches cell ({i}, {j}))"
                                                       if len(cis) * len(cjs) > 1 else ""))


def check(argv) -> SimpleNamespace:
    """The options, the checkpoint and its world, and the start (``--check`` stops here; main does it again)."""
    from cirl_rl.core.io import torch_load
    from cirl_rl.model.world import world_from_dict

    a = parse(argv)
    data = torch_load(a.checkpoint, "policy checkpoint or demonstrations file")
    held = data.get("world") if isinstance(data, dict) else None
    held = world_from_dict(held, source=f"{a.checkpoint}[world]") if isinstance(held, dict) else None
    world = load_world(a.world) if a.world is not None else held
    if world is not None and held is not None and world.fingerprint() != held.fingerprint():
        world = None       # another world: the policy loader names both (main), before any start is read
    if world is not None:
        if a.start is not None:
            check_start_cell(world, tuple(a.start), f"--start {a.start[0]} {a.start[1]}")
        else:
            check_start_xy(world, *a.start_xy, f"--start-xy {a.start_xy[0]:g} {a.start_xy[1]:g}")
    return a


def _is_continuous(path: Path) -> bool:
    from cirl_rl.continuous.policy_io import is_continuous_checkpoint

    try:
        return is_continuous_checkpoint(path)
    except ValueError:  # unreadable: the tabular loader gives its own message
        return False


def _fail(msg: str) -> int:
    raise ConfigError(msg)


def main(argv=None) -> int:
    """``python recipes/robot_rollout.py ...`` under the one error boundary: the exit status (2: bad input)."""
    from cirl_rl.app.experiment import run_cli

    try:
        run_cli(_main, list(sys.argv[1:] if argv is None else argv), check=check)
    except SystemExit as e:
        return int(e.code or 0)
    return 0


def _main(argv) -> int:
    a = parse(argv)
    if a.checkpoint.is_file() and _is_continuous(a.checkpoint):
        return main_continuous(a)
    bad = [f for f, v in (("--start-xy", a.start_xy), ("--max-time", a.max_time), ("--lookahead", a.lookahead))
           if v is not None]
    if bad:
        return _fail(f"{' '.join(bad)} only apply to continuous checkpoints (recipes/sac_cirl.py); {a.checkpoint} "
                     f"holds a tabular policy")
    a.mode = a.mode or "mpc"
    a.max_steps = 100 if a.max_steps is None else a.max_steps
    world = load_world(a.world) if a.world is not None else None
    lp = load_robot_policy(a.checkpoint, world, run=a.run)
    world = world or lp.world
    start = tuple(a.start)
    check_start_cell(world, start, f"--start {start[0]} {start[1]}")
    cfg = RolloutConfig(mode=a.mode, greedy=not a.sample, max_steps=a.max_steps, timing=MoveTiming(),
                        safety=SafetyConfig(max_pose_age=a.max_pose_age))
    a.out.mkdir(parents=True, exist_ok=True)
    options = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()}
    atomic_write_json(a.out / "config.json", {"options": options, "rollout": cfg.to_dict(),
                                              "world": world.source, "policy": lp.source})
    model = SimModel.benign() if a.benign else SimModel.lab()
    noise = WheelNoise.none() if a.no_wheel_noise else model.noise
    traj = a.out / "trajectory.pt"

    def run(bag):
        return run_sim_rollout(world, lp.probs, start, cfg, yaw=a.yaw, model=model, noise=noise, drop=a.drop,
                               jitter=a.jitter, seed=a.seed, out_path=traj, bag=bag,
                               meta={"policy_source": lp.source, "world_source": world.source,
                                     "recipe": "robot_rollout"})

    res, summary = _simulate(a, world, lp.source, model, run, {})
    trace = [[p[1], p[2]] for p in res.agent.recorder.trace]
    stop = summary["stop"]
    title = (f"{Path(lp.source).name} from {start}: {summary['outcome']} after {summary['steps']} steps"
             + (f"\n({stop['reason']})" if stop else ""))
    plot_rollout(world, a.out / "path.png", policy=lp.probs, trace=trace, true_trace=res.true_trace[:, 1:3],
                 cells=summary["cells"], title=title)
    return _report(a, summary, traj, "steps")


def _simulate(a: SimpleNamespace, world, source: str, model, run, bag_meta: dict):
    """Open the rollout's bag (unless ``--no-bag``), ``run(bag)`` the simulated rollout, close the bag; returns the
    result and the agent's summary with the recipe's common fields."""
    bag = None
    if not a.no_bag:
        shutil.rmtree(a.out / "bag", ignore_errors=True)  # one bag per rollout: the folder is rewritten
        bag = RolloutBag(a.out / "bag", 1, {"fingerprint": world.fingerprint(), "world": world.source,
                                            "policy": source, "recipe": "robot_rollout", **bag_meta})
    try:
        res = run(bag)
    finally:
        if bag is not None:
            bag.close()
    summary = res.agent.summary()
    travel = res.extras["travel_after_stop_m"]
    summary.update(sim_time=res.sim_time, pose_messages={"sent": res.link.sent, "dropped": res.link.dropped},
                   figure=str(a.out / "path.png"), model=model.name,
                   max_travel_after_stop_m=0.0 if travel is None else travel,
                   entered_constrained_cells=res.extras["entered_constrained_cells"],
                   bag=None if bag is None else {"path": str(bag.path), "counts": dict(bag.counts)})
    return res, summary


def _report(a: SimpleNamespace, summary: dict, traj: Path, unit: str) -> int:
    """Write ``summary.json``, print the outcome; 1 if the trajectory could not be written."""
    stop = summary["stop"]
    atomic_write_json(a.out / "summary.json", summary)
    print(f"{summary['outcome']} after {summary['steps']} {unit}"
          + (f" (stop: {stop['reason']}: {stop['detail']})" if stop else "")
          + f"; trajectory {traj}, figure {a.out / 'path.png'}")
    if summary["save_errors"]:
        print(f"error: the trajectory could not be written: {summary['save_errors'][-1]}", file=sys.stderr)
        return 1
    return 0


def main_continuous(a: SimpleNamespace) -> int:
    """The continuous path: a SAC-CIRL actor in wheel mode on the simulated Jetbot."""
    from cirl_rl_robot.continuous import ContinuousConfig, run_sim_continuous

    from cirl_rl.continuous.policy_io import load_continuous_policy

    bad = []
    if a.mode == "mpc":
        bad.append("--mode mpc (the MPC action server takes the one-cell goals of tabular policies; a continuous "
                   "actor drives the wheels directly: leave --mode out or give --mode wheels)")
    if a.sample:
        bad.append("--sample (samples pi(.|s) of a tabular policy; the robot runs the actor's deterministic mode)")
    if bad:
        return _fail(f"{a.checkpoint} is a continuous checkpoint; not for continuous policies: " + "; ".join(bad))
    world = load_world(a.world) if a.world is not None else None
    pol = load_continuous_policy(a.checkpoint, world, run=a.run)
    cfg = ContinuousConfig(max_steps=600 if a.max_steps is None else a.max_steps, max_time=a.max_time,
                           lookahead_ticks=2 if a.lookahead is None else a.lookahead,
                           safety=SafetyConfig(max_pose_age=a.max_pose_age))
    world = world or pol.world
    if a.start_xy is not None:
        start = (float(a.start_xy[0]), float(a.start_xy[1]))
        check_start_xy(world, *start, f"--start-xy {start[0]:g} {start[1]:g}")
    else:
        i, j = a.start
        check_start_cell(world, (i, j), f"--start {i} {j}")
        start = tuple(float(c) for c in world.cell_to_metres(i, j))
    a.out.mkdir(parents=True, exist_ok=True)
    options = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()}
    atomic_write_json(a.out / "config.json", {"options": options, "rollout": cfg.to_dict(), "world": world.source,
                                              "policy": pol.source, "env_params": pol.params.to_dict()})
    model = SimModel.benign() if a.benign else SimModel.lab()
    noise = WheelNoise.none() if a.no_wheel_noise else model.noise
    traj = a.out / "trajectory.pt"

    def run(bag):
        return run_sim_continuous(world, pol, start, cfg, yaw=a.yaw, model=model, noise=noise, drop=a.drop,
                                  jitter=a.jitter, seed=a.seed, out_path=traj, bag=bag,
                                  meta={"policy_source": pol.source, "world_source": world.source,
                                        "recipe": "robot_rollout"})

    res, summary = _simulate(a, world, pol.source, model, run, {"mode": "wheels", "policy_kind": "continuous"})
    summary.update(start=list(start), wheels_after_end=res.extras["wheels_after_end"])
    trace = [[p[1], p[2]] for p in res.agent.recorder.trace]
    stop = summary["stop"]
    title = (f"{Path(pol.source).name} (continuous) from ({start[0]:.2f}, {start[1]:.2f}): {summary['outcome']} "
             f"after {summary['steps']} ticks" + (f"\n({stop['reason']})" if stop else ""))
    plot_rollout(world, a.out / "path.png", trace=trace, true_trace=res.true_trace[:, 1:3], title=title)
    return _report(a, summary, traj, "ticks")


if __name__ == "__main__":
    raise SystemExit(main())
