"""The bad-input corpus of every entry point (issue #20): the training recipes are in ``test_bad_input.py``; here
``transfer.py``, ``sb3_retrain.py``, ``sweep.py``, ``robot_rollout.py``, ``sac_cirl.py``, ``make_expert.py``,
``python -m cirl_rl.export`` and the training recipes' newer checks (meaning and cost).

Each case ends in exit status 2 and one line ``error: ...`` naming the key or the file, within 10 s, with no
traceback. The cases come from the classes of the issue: a value of the wrong type or range, a key twice or
unknown, a file that is missing or not what it claims (another learner's checkpoint, demonstrations for a
checkpoint, garbage), a world whose exits cannot be reached or whose moves jump over a constraint, a start on an
exit or a wall, sizes that cannot fit in memory.
"""

import copy
import importlib.util
import json
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "recipes"))

from test_bad_input import CASES as TRAINING_CASES  # noqa: E402
from test_bad_input import FAST, WORLD  # noqa: E402


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"corpus_{name}", ROOT / "recipes" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _write_world(tmp: Path, name: str = "w.json", **change) -> Path:
    d = copy.deepcopy(WORLD)
    d.update(change)
    p = tmp / name
    p.write_text(json.dumps(d))
    return p


def _sac_checkpoint(path: Path, world) -> Path:
    """A file in the layout recipes/sac_cirl.py writes (tests/robot/lab_harness.py's constant actor)."""
    spec = importlib.util.spec_from_file_location("corpus_lab_harness", ROOT / "tests" / "robot" / "lab_harness.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod.continuous_checkpoint(path, world)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Real inputs to misuse: a tabular checkpoint and demonstrations of the 6x6 world, a SAC-shaped checkpoint,
    garbage, a file where a folder is wanted, a finished rollout folder."""
    from sgda_cirl import main

    from cirl_rl.app.experiment import sample_demonstrations
    from cirl_rl.model.cmdp import TabularCMDP
    from cirl_rl.model.constrained import dual_ascent_expert
    from cirl_rl.model.demos import save_demonstrations
    from cirl_rl.model.world import load_world

    tmp = tmp_path_factory.mktemp("corpus")
    world = load_world(ROOT / "envs" / "gridworld_6x6.json")
    cmdp = TabularCMDP.from_world(world)
    expert = dual_ascent_expert(cmdp, 0.1)
    td = sample_demonstrations(cmdp, expert.pi, 20, 20, seed=0)
    save_demonstrations(tmp / "demos.pt", td, world, expert={"pi": expert.pi, "mu": expert.mu, "xi": expert.xi})
    main([f"world={ROOT / 'envs' / 'gridworld_6x6.json'}", f"output.dir={tmp / 'run'}", *FAST])
    (tmp / "garbage.pt").write_bytes(b"\x80\x02garbage")
    (tmp / "afile").write_text("x")
    np.savez(tmp / "noreward.npz", cells=np.zeros((36, 2)))
    good = tmp / "good.npz"
    np.savez(good, reward=np.zeros((1, 36, 4)))
    (tmp / "truncated.npz").write_bytes(good.read_bytes()[:40])
    from cirl_rl.model.export import export_reward

    export_reward(tmp / "run" / "checkpoint.pt", tmp / "export", "reward")
    done = tmp / "rollout"
    done.mkdir()
    (done / "summary.json").write_text("{}")
    return {"ckpt": tmp / "run" / "checkpoint.pt", "demos": tmp / "demos.pt",
            "sac": _sac_checkpoint(tmp / "sac.pt", world), "garbage": tmp / "garbage.pt", "file": tmp / "afile",
            "noreward": tmp / "noreward.npz", "truncated": tmp / "truncated.npz", "done": done,
            "tiny_world": _write_world(tmp, "tiny.json"), "tmp": tmp, "export": tmp / "export"}


def _run(entry: str, argv: list[str], capfd) -> tuple[int, str, float]:
    """One entry point in-process, under its own boundary: (exit status, stderr, seconds)."""
    from cirl_rl.app.experiment import check_training_inputs, run_cli

    capfd.readouterr()
    t0 = time.perf_counter()
    code = 0
    try:
        if entry == "robot_rollout":
            code = _load("robot_rollout").main(argv)
        elif entry == "export":
            from cirl_rl.export import main
            main(argv)
        elif entry == "sweep":
            mod = _load("sweep")
            run_cli(mod.main, argv, check=mod.check)
        elif entry == "sac_cirl":
            mod = _load("sac_cirl")
            run_cli(mod.main, argv, check=lambda a: check_training_inputs(a, "sac_cirl"))
        elif entry in ("sgda_cirl", "gda_cirl", "q_cirl"):
            from sgda_cirl import main as train
            run_cli(lambda a: train(a, default_config=entry), argv, check=lambda a: check_training_inputs(a, entry))
        else:
            run_cli(_load(entry).main, argv)
    except SystemExit as e:
        code = e.code
    return code, capfd.readouterr().err, time.perf_counter() - t0


F = files  # the builders take (f: the files fixture's dict, t: the case's own temporary folder)
G6 = str(ROOT / "envs" / "gridworld_6x6.json")
MOVED = str(ROOT / "envs" / "transfer" / "gridworld_6x6_moved.json")
UNREACHABLE = {"actions": [[2, 0], [0, 2]], "obstacles": {}, "nu0": [[0, 1]]}
JUMPS = {"actions": [[0, -1], [2, 0], [0, 1], [-2, 0]]}

CASES = [
    # ------------------------------------------------------------------ transfer.py
    ("transfer-runs-fraction", "transfer", lambda f, t: ["train.runs=2.5"], r"'train.runs' must be an integer"),
    ("transfer-beta-nan", "transfer", lambda f, t: ["beta=.nan"], r"'beta' must be a finite"),
    ("transfer-threads-zero", "transfer", lambda f, t: ["threads=0"], r"'threads' must be >= 1"),
    ("transfer-solver-unknown", "transfer", lambda f, t: ["solvers=[entropy,foo]"], r"'solvers'.*'foo'"),
    ("transfer-beta-bool", "transfer", lambda f, t: ["beta=true"], r"'beta' expects a number"),
    ("transfer-section-scalar", "transfer", lambda f, t: ["output=3"], r"'output'.*is a section"),
    ("transfer-key-twice", "transfer", lambda f, t: ["threads=1", "threads=2"], r"'threads' is given twice"),
    ("transfer-worlds-empty", "transfer", lambda f, t: ["worlds=[]"], r"'worlds'"),
    ("transfer-unknown-key", "transfer", lambda f, t: ["solver=[lp]"], r"no key 'solver'.*did you mean 'solvers'"),
    ("transfer-no-equals", "transfer", lambda f, t: ["threads"], r"expected key=value"),
    ("transfer-max-iter-zero", "transfer", lambda f, t: ["train.max_iter=0"], r"'train.max_iter' must be >= 1"),
    ("transfer-checkpoint-missing", "transfer", lambda f, t: [f"checkpoints=[{t / 'nope.pt'}]"], r"nope\.pt"),
    ("transfer-checkpoint-sac", "transfer", lambda f, t: [f"checkpoints=[{f['sac']}]", f"worlds=[{MOVED}]"],
     r"sac\.pt: a SAC-CIRL checkpoint"),
    ("transfer-checkpoint-demos", "transfer", lambda f, t: [f"checkpoints=[{f['demos']}]", f"worlds=[{MOVED}]"],
     r"demos\.pt: not a cirl-rl training checkpoint"),
    ("transfer-checkpoint-garbage", "transfer", lambda f, t: [f"checkpoints=[{f['garbage']}]"], r"garbage\.pt"),
    ("transfer-checkpoints-number", "transfer", lambda f, t: ["checkpoints=5"], r"'checkpoints'"),
    ("transfer-world-missing", "transfer", lambda f, t: [f"checkpoints=[{f['ckpt']}]", f"worlds=[{t / 'no.json'}]"],
     r"no\.json"),
    ("transfer-world-other-grid", "transfer",
     lambda f, t: [f"checkpoints=[{f['ckpt']}]", f"worlds=[{f['tiny_world']}]"], r"tiny\.json"),
    ("transfer-output-file", "transfer", lambda f, t: [f"checkpoints=[{f['ckpt']}]", f"output.dir={f['file']}"],
     r"afile"),
    ("transfer-figures-string", "transfer", lambda f, t: ["output.figures=maybe"], r"'output.figures'"),
    # ------------------------------------------------------------------ sb3_retrain.py
    ("sb3-n-steps-negative", "sb3_retrain", lambda f, t: ["ppo.n_steps=-5"], r"'ppo.n_steps' must be >= 2"),
    ("sb3-batch-one", "sb3_retrain", lambda f, t: ["ppo.batch_size=1"], r"'ppo.batch_size' must be >= 2"),
    ("sb3-seed-fraction", "sb3_retrain", lambda f, t: ["seed=1.5"], r"'seed' must be an integer"),
    ("sb3-algo-unknown", "sb3_retrain", lambda f, t: ["algo=sac"], r"'algo'.*'sac'"),
    ("sb3-eta-negative", "sb3_retrain", lambda f, t: ["lagrange.eta_xi=-1"], r"'lagrange.eta_xi' must be >= 0"),
    ("sb3-timesteps-zero", "sb3_retrain", lambda f, t: ["total_timesteps=0"], r"'total_timesteps' must be >= 1"),
    ("sb3-reward-missing", "sb3_retrain", lambda f, t: [f"reward={t / 'nope.pt'}"], r"nope\.pt"),
    ("sb3-reward-sac", "sb3_retrain", lambda f, t: [f"reward={f['sac']}"], r"sac\.pt: a SAC-CIRL checkpoint"),
    ("sb3-reward-demos", "sb3_retrain", lambda f, t: [f"reward={f['demos']}"], r"demos\.pt"),
    ("sb3-reward-truncated-npz", "sb3_retrain", lambda f, t: [f"reward={f['truncated']}"], r"truncated\.npz"),
    ("sb3-reward-npz-no-array", "sb3_retrain", lambda f, t: [f"reward={f['noreward']}"], r"noreward\.npz"),
    ("sb3-run-out-of-range", "sb3_retrain", lambda f, t: [f"reward={f['ckpt']}", "run=99"], r"run"),
    ("sb3-world-missing", "sb3_retrain", lambda f, t: [f"reward={f['ckpt']}", f"world={t / 'no.json'}"],
     r"no\.json"),
    ("sb3-world-other-grid", "sb3_retrain", lambda f, t: [f"reward={f['ckpt']}", f"world={f['tiny_world']}"],
     r"grid|tiny\.json"),
    ("sb3-exploration-above-one", "sb3_retrain", lambda f, t: ["dqn.exploration_fraction=2"],
     r"'dqn.exploration_fraction' must be"),
    ("sb3-beta-zero", "sb3_retrain", lambda f, t: ["beta=0"], r"'beta' must be > 0"),
    ("sb3-episode-steps-zero", "sb3_retrain", lambda f, t: ["max_episode_steps=0"], r"'max_episode_steps'"),
    ("sb3-threads-zero", "sb3_retrain", lambda f, t: ["threads=0"], r"'threads'"),
    ("sb3-key-twice", "sb3_retrain", lambda f, t: ["seed=1", "seed=2"], r"'seed' is given twice"),
    ("sb3-unknown-key", "sb3_retrain", lambda f, t: ["algorithm=ppo"], r"no key 'algorithm'"),
    ("sb3-learning-rate-nan", "sb3_retrain", lambda f, t: ["ppo.learning_rate=.nan"], r"'ppo.learning_rate'"),
    # ------------------------------------------------------------------ sweep.py
    ("sweep-samples-zero", "sweep", lambda f, t: ["random.optim.eta_w=[0.1,1]", "samples=0"],
     r"samples must be >= 1"),
    ("sweep-samples-negative", "sweep", lambda f, t: ["random.optim.eta_w=[0.1,1]", "samples=-5"],
     r"samples must be >= 1"),
    ("sweep-seeds-fraction", "sweep", lambda f, t: ["grid.optim.eta_w=[0.1,1]", "seeds=2.5"], r"seeds.*whole"),
    ("sweep-seeds-zero", "sweep", lambda f, t: ["grid.optim.eta_w=[0.1,1]", "seeds=0"], r"seeds must be >= 1"),
    ("sweep-out-and-output-dir", "sweep",
     lambda f, t: ["grid.optim.eta_w=[0.1,1]", f"out={t / 'a'}", f"output.dir={t / 'b'}"], r"'out' and 'output.dir'"),
    ("sweep-key-twice", "sweep", lambda f, t: ["grid.optim.eta_w=[0.1,1]", "seeds=2", "seeds=3"], r"given twice"),
    ("sweep-cpus-zero", "sweep", lambda f, t: ["grid.optim.eta_w=[0.1,1]", "ray.cpus_per_trial=0"],
     r"cpus_per_trial must be > 0"),
    ("sweep-samples-without-random", "sweep", lambda f, t: ["grid.optim.eta_w=[0.1,1]", "samples=3"],
     r"'samples'"),
    ("sweep-grid-empty", "sweep", lambda f, t: ["grid.optim.eta_w=[]"], r"takes a list"),
    ("sweep-grid-unknown-key", "sweep", lambda f, t: ["grid.optim.eta_qq=[0.1,1]"], r"'optim.eta_qq'"),
    ("sweep-grid-scalar", "sweep", lambda f, t: ["grid.optim.eta_w=5"], r"takes a list"),
    ("sweep-mode-unknown", "sweep", lambda f, t: ["grid.optim.eta_w=[0.1,1]", "mode=median"], r"'mode'"),
    ("sweep-metric-unknown", "sweep", lambda f, t: ["grid.optim.eta_w=[0.1,1]", "metric=foo"], r"'metric'"),
    ("sweep-engine-unknown", "sweep", lambda f, t: ["grid.optim.eta_w=[0.1,1]", "engine=spark"], r"'engine'"),
    ("sweep-nothing-swept", "sweep", lambda f, t: ["seeds=2"], r"needs at least one swept key"),
    ("sweep-log-range-negative", "sweep", lambda f, t: ["random.optim.eta_w=[-1,1,log]", f"out={t / 's'}"],
     r"log-uniform range"),
    ("sweep-swept-twice", "sweep", lambda f, t: ["grid.optim.eta_w=[0.1,1]", "random.optim.eta_w=[0.1,1]"],
     r"swept twice"),
    ("sweep-no-equals", "sweep", lambda f, t: ["grid.optim.eta_w"], r"expected key=value"),
    ("sweep-asha-number", "sweep", lambda f, t: ["grid.optim.eta_w=[0.1,1]", "asha=5"], r"asha expects true/false"),
    # ------------------------------------------------------------------ robot_rollout.py
    ("robot-drop-above-one", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0", "0",
                                                           "--out", str(t / "o"), "--drop", "1.5"], r"'drop'"),
    ("robot-jitter-negative", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0", "0",
                                                            "--out", str(t / "o"), "--jitter", "-1"], r"'jitter'"),
    ("robot-seed-negative", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0", "0",
                                                          "--out", str(t / "o"), "--seed", "-1"], r"'seed'"),
    ("robot-max-steps-negative", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0", "0",
                                                               "--out", str(t / "o"), "--max-steps", "-1"],
     r"'max_steps'"),
    ("robot-out-is-file", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0", "0",
                                                        "--out", str(f["file"])], r"afile is a file"),
    ("robot-start-xy-nan", "robot_rollout", lambda f, t: ["--checkpoint", str(f["sac"]), "--start-xy", "nan", "nan",
                                                         "--out", str(t / "o")], r"'start_xy\[0\]' must be a finite"),
    ("robot-start-xy-overflow", "robot_rollout", lambda f, t: ["--checkpoint", str(f["sac"]), "--start-xy", "1e400",
                                                              "0", "--out", str(t / "o")], r"'start_xy\[0\]'"),
    ("robot-start-twice", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0", "0",
                                                        "start=[1,0]", "--out", str(t / "o")], r"given twice"),
    ("robot-start-one-value", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0"],
     r"'--start' takes 2 values"),
    ("robot-unknown-flag", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--strat", "0", "0"],
     r"'--strat'.*did you mean '--start'"),
    ("robot-no-checkpoint", "robot_rollout", lambda f, t: ["--start", "0", "0", "--out", str(t / "o")],
     r"'checkpoint' is required"),
    ("robot-no-out", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0", "0"],
     r"'out' is required"),
    ("robot-no-start", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--out", str(t / "o")],
     r"give the start"),
    ("robot-start-on-exit", "robot_rollout", lambda f, t: ["checkpoint=" + str(f["demos"]), "start=[3,5]",
                                                          "out=" + str(t / "o")], r"on an exit"),
    ("robot-start-on-constrained", "robot_rollout", lambda f, t: ["checkpoint=" + str(f["demos"]), "start=[1,1]",
                                                                 "out=" + str(t / "o")], r"constrained by"),
    ("robot-start-off-grid", "robot_rollout", lambda f, t: ["checkpoint=" + str(f["demos"]), "start=[40,1]",
                                                           "out=" + str(t / "o")], r"outside the 6x6 grid"),
    ("robot-start-xy-corner", "robot_rollout", lambda f, t: ["--checkpoint", str(f["sac"]), "--start-xy", "0.5",
                                                            "0.5", "--out", str(t / "o")], r"touches cell \(1, 1\)"),
    ("robot-start-xy-off-map", "robot_rollout", lambda f, t: ["--checkpoint", str(f["sac"]), "--start-xy", "50", "0",
                                                             "--out", str(t / "o")], r"off the map"),
    ("robot-checkpoint-missing", "robot_rollout", lambda f, t: ["--checkpoint", str(t / "nope.pt"), "--start", "0",
                                                               "0", "--out", str(t / "o")], r"nope\.pt"),
    ("robot-checkpoint-garbage", "robot_rollout", lambda f, t: ["--checkpoint", str(f["garbage"]), "--start", "0",
                                                               "0", "--out", str(t / "o")], r"garbage\.pt"),
    ("robot-mode-unknown", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0", "0",
                                                         "--out", str(t / "o"), "--mode", "fly"], r"'mode'"),
    ("robot-run-negative", "robot_rollout", lambda f, t: ["--checkpoint", str(f["ckpt"]), "--start", "0", "0",
                                                         "--out", str(t / "o"), "--run", "-1"], r"'run'"),
    ("robot-yaw-nan", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0", "0",
                                                    "--out", str(t / "o"), "--yaw", "nan"], r"'yaw'"),
    ("robot-pose-age-zero", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0", "0",
                                                          "--out", str(t / "o"), "--max-pose-age", "0"],
     r"'max_pose_age'"),
    ("robot-out-holds-rollout", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0", "0",
                                                              "--out", str(f["done"])], r"already holds a rollout"),
    ("robot-sample-string", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "start=[0,0]",
                                                          "sample=maybe", "--out", str(t / "o")], r"'sample'"),
    ("robot-xy-with-tabular", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start-xy", "0", "0",
                                                            "--out", str(t / "o")], r"only apply to continuous"),
    ("robot-mpc-with-sac", "robot_rollout", lambda f, t: ["--checkpoint", str(f["sac"]), "--start", "0", "0",
                                                         "--out", str(t / "o"), "--mode", "mpc"],
     r"continuous checkpoint"),
    ("robot-world-missing", "robot_rollout", lambda f, t: ["--checkpoint", str(f["demos"]), "--start", "0", "0",
                                                          "--out", str(t / "o"), "--world", str(t / "no.json")],
     r"no\.json"),
    # ------------------------------------------------------------------ python -m cirl_rl.export
    ("export-missing", "export", lambda f, t: [str(t / "nope.pt")], r"nope\.pt"),
    ("export-demos", "export", lambda f, t: [str(f["demos"])], r"demos\.pt: not a cirl-rl training checkpoint"),
    ("export-sac", "export", lambda f, t: [str(f["sac"])], r"sac\.pt: a SAC-CIRL checkpoint"),
    ("export-garbage", "export", lambda f, t: [str(f["garbage"])], r"garbage\.pt"),
    ("export-out-file", "export", lambda f, t: [str(f["ckpt"]), f"out={f['file']}"], r"afile is a file"),
    ("export-name-path", "export", lambda f, t: [str(f["ckpt"]), "name=../x"], r"'name' is a file stem"),
    ("export-name-empty", "export", lambda f, t: [str(f["ckpt"]), "name=''"], r"'name'"),
    ("export-unknown-key", "export", lambda f, t: [str(f["ckpt"]), "nmae=x"], r"'nmae'.*did you mean 'name'"),
    ("export-key-twice", "export", lambda f, t: [str(f["ckpt"]), "--out", str(t), f"out={t}"], r"given twice"),
    ("export-two-positionals", "export", lambda f, t: [str(f["ckpt"]), str(f["ckpt"])], r"expected key=value"),
    ("export-nothing", "export", lambda f, t: [], r"give the checkpoint"),
    ("export-would-overwrite", "export", lambda f, t: [str(f["ckpt"]), f"out={f['export']}"],
     r"already holds reward\.npz.*overwrite=true"),
    ("sb3-output-holds-a-run", "sb3_retrain", lambda f, t: [f"reward={f['ckpt']}", f"output.dir={f['ckpt'].parent}"],
     r"'output.dir'.*already holds"),
    ("export-unknown-flag", "export", lambda f, t: [str(f["ckpt"]), "--ouy", str(t)], r"'--ouy'"),
    # ------------------------------------------------------------------ sac_cirl.py
    ("sac-tabular-config", "sac_cirl", lambda f, t: ["config=sgda_cirl"], r"trains algorithm 'sgda'.*sgda_cirl\.py"),
    ("sac-runs-zero", "sac_cirl", lambda f, t: ["runs=0"], r"'runs'"),
    ("sac-hidden-zero", "sac_cirl", lambda f, t: ["sac.hidden=0"], r"'sac.hidden'"),
    ("sac-buffer-too-large", "sac_cirl", lambda f, t: ["sac.buffer_size=100000000000"],
     r"'sac.buffer_size'.*at most sac.buffer_size="),
    ("sac-dt-zero", "sac_cirl", lambda f, t: ["env.dt=0"], r"'env.dt'"),
    ("sac-unknown-key", "sac_cirl", lambda f, t: ["sac.hiden=8"], r"'sac.hiden'.*did you mean 'sac.hidden'"),
    ("sac-key-twice", "sac_cirl", lambda f, t: ["runs=1", "runs=2"], r"'runs' is given twice"),
    ("sac-world-missing", "sac_cirl", lambda f, t: [f"world={t / 'no.json'}"], r"no\.json"),
    ("sac-threads-zero", "sac_cirl", lambda f, t: ["threads=0"], r"'threads'"),
    ("sac-expert-fraction-one", "sac_cirl", lambda f, t: ["sac.expert_fraction=1"], r"'sac.expert_fraction'"),
    ("sac-resume-garbage", "sac_cirl", lambda f, t: [f"resume={f['garbage']}"], r"'resume'"),
    # ------------------------------------------------------------------ make_expert.py
    ("expert-n-fraction", "make_expert", lambda f, t: ["n=2.5"], r"'n' must be an integer"),
    ("expert-gamma-one", "make_expert", lambda f, t: ["gamma=1"], r"'gamma'"),
    ("expert-seed-negative", "make_expert", lambda f, t: ["seed=-1"], r"'seed'"),
    ("expert-unknown-key", "make_expert", lambda f, t: ["horizn=5"], r"'horizn'"),
    ("expert-key-twice", "make_expert", lambda f, t: ["n=5", "n=6"], r"'n' is given twice"),
    ("expert-out-holds-demos", "make_expert", lambda f, t: [f"out={f['demos'].parent}"], r"already holds demonstr"),
    ("expert-beta-nan", "make_expert", lambda f, t: ["beta=.nan"], r"'beta'"),
    ("expert-out-file", "make_expert", lambda f, t: [f"out={f['file']}"], r"afile is a file"),
    ("expert-unreachable-exit", "make_expert", lambda f, t: [f"world={_write_world(t, **UNREACHABLE)}"],
     r"w\.json: field 'exits': no exit can be reached"),
    ("expert-too-many-steps", "make_expert", lambda f, t: ["n=1000000000", "horizon=1000000"],
     r"'n' x 'horizon'.*at most"),
    # ------------------------------------------------------------------ training recipes: meaning and cost
    ("train-unreachable-exit", "sgda_cirl", lambda f, t: [f"world={_write_world(t, **UNREACHABLE)}"],
     r"field 'exits': no exit can be reached"),
    ("train-jump-over-constraint", "sgda_cirl", lambda f, t: [f"world={_write_world(t, **JUMPS)}"],
     r"field 'actions\[1\]'.*jumps over the constrained cell"),
    ("train-allow-jumps-string", "sgda_cirl", lambda f, t: [f"world={_write_world(t, allow_jumps='yes')}"],
     r"field 'allow_jumps'"),
    ("train-drift-huge", "sgda_cirl",
     lambda f, t: [f"world={_write_world(t, drift={'move': [10 ** 20, 0], 'probability': 0.1})}"],
     r"field 'drift.move'"),
    ("train-runs-too-many", "sgda_cirl", lambda f, t: ["runs=100000000", f"world={G6}"], r"at most .*runs="),
    ("train-batch-too-large", "sgda_cirl", lambda f, t: ["collector.batch_size=1000000000", f"world={G6}"],
     r"'collector.batch_size'.*at most collector.batch_size="),
    ("train-horizon-too-long", "gda_cirl", lambda f, t: ["expert.horizon=100000000", f"world={G6}"],
     r"'expert.horizon'"),
    ("train-key-twice", "sgda_cirl", lambda f, t: ["beta=0.1", "beta=0.2"], r"'beta' is given twice"),
    ("train-resume-sac", "sgda_cirl", lambda f, t: [f"resume={f['sac']}"], r"another learner.*sac_cirl\.py"),
    ("train-resume-demos", "sgda_cirl", lambda f, t: [f"resume={f['demos']}"], r"not a cirl-rl training checkpoint"),
    ("train-sac-config", "sgda_cirl", lambda f, t: ["config=sac_cirl"], r"trains algorithm 'sac'.*sac_cirl\.py"),
    ("q-dual-option-typo", "q_cirl", lambda f, t: ["dual.reward_kwargs.divergnce=plain"],
     r"dual.reward_kwargs.divergence"),
    ("q-implicit-option-typo", "q_cirl", lambda f, t: ["config=q_cirl_implicit", "loss.q_kwargs.alpah=1"],
     r"loss.q_kwargs.alpha"),
    ("q-option-not-a-number", "q_cirl", lambda f, t: ["config=q_cirl_implicit", "loss.q_kwargs.alpha=abc"],
     r"'loss.q_kwargs.alpha' expects a number"),
    ("q-option-not-a-flag", "q_cirl", lambda f, t: ["config=q_cirl_implicit", "loss.q_kwargs.use_targets=maybe"],
     r"'loss.q_kwargs.use_targets' expects true/false"),
    ("q-option-infinite", "q_cirl", lambda f, t: ["config=q_cirl_implicit", "loss.q_kwargs.alpha=.inf"],
     r"'loss.q_kwargs.alpha' must be a finite"),
    ("q-constraint-option-names-its-key", "q_cirl",
     lambda f, t: ["config=q_cirl_implicit", "loss.constraint_q_kwargs.normalise=foo"], r"'loss.constraint_q_kwargs'"),
    ("pid-gain-not-a-number", "sgda_cirl", lambda f, t: ["dual.constraint=pid", "dual.constraint_kwargs.kp=abc"],
     r"dual.constraint_kwargs.kp"),
    ("gda-unreachable-exit", "gda_cirl", lambda f, t: [f"world={_write_world(t, **UNREACHABLE)}"],
     r"no exit can be reached"),
]


def test_the_corpus_covers_every_entry_point_with_150_cases():
    entries = {c[1] for c in CASES}
    assert {"transfer", "sb3_retrain", "sweep", "robot_rollout", "export", "sac_cirl", "make_expert",
            "sgda_cirl", "gda_cirl", "q_cirl"} <= entries
    assert len({c[0] for c in CASES}) == len(CASES)
    assert len(CASES) + len(TRAINING_CASES) >= 150, len(CASES) + len(TRAINING_CASES)


@pytest.mark.parametrize("entry,build,pattern", [pytest.param(e, b, p, id=i) for i, e, b, p in CASES])
def test_every_entry_point_exits_2_with_one_line(entry, build, pattern, files, tmp_path, capfd, monkeypatch):
    monkeypatch.setenv("CIRL_RL_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)                     # nothing a case writes by default lands in the checkout
    argv = build(files, tmp_path)
    if entry in ("sgda_cirl", "gda_cirl", "q_cirl", "sac_cirl"):
        given = {a.split("=", 1)[0] for a in argv}
        base = [f"world={files['tiny_world']}", f"output.dir={tmp_path / 'out'}", "runs=1", "max_iter=2"]
        argv = [a for a in base if a.split("=", 1)[0] not in given] + argv
    code, err, seconds = _run(entry, argv, capfd)
    lines = [x for x in err.splitlines() if x.strip()]
    assert code == 2, f"exit {code}, stderr: {err[-800:]}"
    assert "Traceback" not in err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert re.search(pattern, lines[0]), lines[0]
    assert "internal error" not in lines[0]
    assert seconds < 10, seconds


def test_an_unexpected_exception_is_one_line_with_exit_1_and_debug_shows_it(capfd):
    """After the input checks, a bug is reported in one line (the exception named, a pointer to --debug), exit 1;
    --debug lets the traceback through."""
    from cirl_rl.app.experiment import run_cli

    def buggy(argv):
        raise KeyError("a bug")

    with pytest.raises(SystemExit) as e:
        run_cli(buggy, [])
    err = capfd.readouterr().err.strip().splitlines()
    assert e.value.code == 1 and len(err) == 1 and "internal error" in err[0] and "KeyError" in err[0]
    assert "--debug" in err[0]
    with pytest.raises(KeyError):
        run_cli(buggy, ["--debug"])


def test_a_file_not_found_keeps_its_own_words(capfd):
    """OSError(msg) (FileNotFoundError raised with a message, Ray's ConnectionError) is reported with its message,
    not as 'a file: FileNotFoundError'."""
    from cirl_rl.app.experiment import run_cli

    def missing(argv):
        raise FileNotFoundError("no reward checkpoint under outputs/; train one with recipes/sgda_cirl.py")

    with pytest.raises(SystemExit) as e:
        run_cli(missing, [])
    err = capfd.readouterr().err
    assert e.value.code == 2 and "train one with recipes/sgda_cirl.py" in err
