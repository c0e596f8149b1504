"""The commands the documentation shows still run (issue #20): every ``python recipes/<recipe>.py ...`` and
``python -m cirl_rl.export ...`` line of the README, ``docs/``, the recipes' docstrings and the configs' comments
is checked with ``--check`` (the entry point reads and checks every input, then stops: nothing runs, nothing is
written), from the checkout's root as a new user would type it.

A path that names the output of a prior step (``outputs/.../checkpoint.pt``, ``runs/x/...``, ``<stamp>``,
``robot_demos.pt``) is replaced by a file of the same kind made here; a command that needs what CI does not have
(a Ray cluster, a recorded ROS 2 bag) is left out and says so in its own words (``ray.address=auto``, ``.../bag``).
A key the code no longer has, a config that is gone, a value out of range: the test names the file and the line.
"""

import importlib.util
import re
import shlex
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "recipes"))

SOURCES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "recipes").glob("*.py")),
           *sorted((ROOT / "recipes" / "configs").glob("*.yaml"))]
COMMAND = re.compile(r"python (recipes/[a-z_0-9]+\.py|-m cirl_rl\.export)((?:[ \t]+[^\s|`\"#)]+)*)")
#: what CI cannot provide: left out (the docs say what they need next to them)
NEEDS = {"ray.address=": "a Ray cluster", "/bag": "a recorded ROS 2 bag", "best.yaml": "a finished sweep",
         "my_project/": "the worked example's files (tests/test_extending.py writes them and runs it)"}


def doc_commands() -> list[tuple[str, str]]:
    """``(where, command)`` for every documented recipe command, its continuation lines joined."""
    out = []
    for path in SOURCES:
        lines = path.read_text().splitlines()
        for n, line in enumerate(lines):
            for m in COMMAND.finditer(line):
                text = m.group(0)
                k = n
                while line.rstrip().endswith("\\") and k + 1 < len(lines) and m.end() >= len(line.rstrip()) - 1:
                    k += 1
                    line = lines[k]
                    text = text.rstrip("\\ ") + " " + COMMAND.sub("", line).strip().split("#")[0].rstrip("\\ `")
                out.append((f"{path.relative_to(ROOT)}:{n + 1}", text.strip()))
    return out


def _placeholder(arg: str) -> bool:
    return any(p in arg for p in ("...", "<", "{", "runs/x", "outputs/x", "lab_v8", "sac_cirl_final", "runs/sac/",
                                  "robot_demos.pt", "outputs/sac_cirl/", "outputs/a/", "outputs/b/", "envs/my.json"))


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """The outputs of the prior steps the commands name: a tabular checkpoint of the 6x6 world and one of the lab
    maze, a SAC-CIRL checkpoint, demonstrations, an exported reward table."""
    from sgda_cirl import main

    from cirl_rl.model.export import export_reward

    tmp = tmp_path_factory.mktemp("docs")
    fast = ["runs=1", "max_iter=2", "expert.n_trajectories=20", "expert.horizon=20", "hooks.progress=false",
            "hooks.tensorboard=false", "output.figures=false", "hooks.eval_every=1", "expert.cloned_transitions=2000"]
    main([f"output.dir={tmp / 'g6'}", *fast[1:], "runs=4"])           # the commands name runs up to 3
    main(["world=envs/lab_maze.json", f"output.dir={tmp / 'lab'}", *fast])
    spec = importlib.util.spec_from_file_location("docs_lab_harness", ROOT / "tests" / "robot" / "lab_harness.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    from cirl_rl.model.world import load_world

    sac = mod.continuous_checkpoint(tmp / "sac.pt", load_world(ROOT / "envs" / "gridworld_6x6.json"))
    npz, _ = export_reward(tmp / "g6" / "checkpoint.pt", tmp / "export", "reward")
    return {"g6": tmp / "g6" / "checkpoint.pt", "lab": tmp / "lab" / "checkpoint.pt", "sac": sac, "npz": npz,
            "demos": ROOT / "tests" / "data" / "demos_6x6.pt", "tmp": tmp}


def _substitute(argv: list[str], made, tmp: Path) -> list[str]:
    """Each placeholder path replaced by a file of its kind; output folders moved under ``tmp``."""
    lab = any("lab_maze" in a for a in argv)
    out = []
    for i, a in enumerate(argv):
        key, eq, val = a.partition("=")
        value = val if eq else a
        prev = argv[i - 1] if i else ""
        if _placeholder(value) or prev in ("--out", "--checkpoint") or key in ("output.dir", "out"):
            if prev == "--out" or key in ("output.dir", "out"):
                value = str(tmp / f"out{i}")
            elif "sac" in value:
                value = str(made["sac"])
            elif value.endswith(".npz"):
                value = str(made["npz"])
            elif value.endswith("demos.pt"):
                value = str(made["demos_file"])
            elif value.endswith(".pt"):
                value = str(made["lab"] if lab else made["g6"])
            elif value.endswith(".json"):                 # the user's own world
                value = str(ROOT / "envs" / "gridworld_6x6.json")
            elif value.startswith("[") and value.endswith("]"):   # a list of checkpoints
                n = value.count(",") + 1
                value = "[" + ",".join([str(made["g6"])] * n) + "]"
        out.append(f"{key}={value}" if eq else value)
    return out


def _run_check(entry: str, argv: list[str], capfd) -> tuple[int, str]:
    from cirl_rl.app.experiment import check_training_inputs, run_cli

    capfd.readouterr()
    code = 0
    try:
        if entry == "-m cirl_rl.export":
            from cirl_rl.export import main
            main(argv + ["--check"])
        else:
            name = Path(entry).stem
            spec = importlib.util.spec_from_file_location(f"docs_{name}", ROOT / entry)
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
            if name == "robot_rollout":
                code = mod.main(argv + ["--check"])
            elif name in ("sgda_cirl", "gda_cirl", "q_cirl", "sac_cirl"):
                run_cli(lambda a: None, argv + ["--check"], check=lambda a: check_training_inputs(a, name))
            else:
                run_cli(mod.main, argv + ["--check"], check=mod.check)
    except SystemExit as e:
        code = e.code
    cap = capfd.readouterr()
    return code, cap.err + cap.out


COMMANDS = doc_commands()


def test_the_docs_show_commands_of_every_recipe():
    shown = {Path(c.split()[1]).stem for _, c in COMMANDS if c.split()[1].startswith("recipes/")}
    assert {"sgda_cirl", "gda_cirl", "q_cirl", "sac_cirl", "make_expert", "transfer", "sb3_retrain", "sweep",
            "robot_rollout"} <= shown
    assert len(COMMANDS) >= 60


def _prepared(where: str, command: str, made, tmp_path, monkeypatch) -> tuple[str, list[str]]:
    """The entry point and its arguments, placeholders replaced, from the checkout's root; skips (with the reason)
    a command that needs what CI has not, elides its arguments, or resumes a run of its own config."""
    need = next((why for pat, why in NEEDS.items() if pat in command), None)
    if need or re.search(r"\s\.\.\.(\s|$)", command):
        pytest.skip(f"{where}: needs {need or 'the arguments it elides (...)'}")
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("CIRL_RL_CACHE", str(tmp_path / "cache"))
    made = {**made, "demos_file": _demos(made)}
    parts = shlex.split(re.sub(r"\[[^\]=]*--[^\]]*\]", " ", command))   # [--optional args] of a synopsis
    if parts[1] == "-m" and len(parts) == 3:
        pytest.skip(f"{where}: names the command, gives no arguments")
    if any(a.startswith("resume=") for a in parts):
        pytest.skip(f"{where}: resumes a run of its own config (a prior step)")
    entry = parts[1] if parts[1] != "-m" else "-m cirl_rl.export"
    return entry, _substitute(parts[2:] if parts[1] != "-m" else parts[3:], made, tmp_path)


@pytest.mark.parametrize("where,command", COMMANDS, ids=[w for w, _ in COMMANDS])
def test_a_documented_command_passes_its_input_checks(where, command, made, tmp_path, capfd, monkeypatch):
    entry, argv = _prepared(where, command, made, tmp_path, monkeypatch)
    code, text = _run_check(entry, argv, capfd)
    assert code == 0 and "inputs ok" in text, f"{where}: `{command}` -> exit {code}: {text.strip()[-400:]}"


def _demos(made) -> Path:
    """Demonstrations of the lab maze (the robot commands train on recorded lab demonstrations)."""
    p = made["tmp"] / "robot_demos.pt"
    if not p.exists():
        import torch

        from cirl_rl.app.experiment import sample_demonstrations
        from cirl_rl.model.cmdp import TabularCMDP
        from cirl_rl.model.demos import save_demonstrations
        from cirl_rl.model.world import load_world

        world = load_world(ROOT / "envs" / "lab_maze.json")
        cmdp = TabularCMDP.from_world(world)
        pi = torch.full((cmdp.n_states, cmdp.n_actions), 1.0 / cmdp.n_actions, dtype=torch.float64)
        save_demonstrations(p, sample_demonstrations(cmdp, pi, 5, 10, seed=0), world)
    return p


# ------------------------------------------------------------------ slow tier: the commands run, at small sizes
SMALL_TRAIN = ["runs=1", "max_iter=20", "expert.n_trajectories=20", "expert.horizon=20",
               "expert.cloned_transitions=2000", "hooks.eval_every=10", "hooks.log_every=10", "hooks.progress=false",
               "hooks.tensorboard=false", "output.figures=false"]
SMALL_SAC = ["runs=1", "max_iter=20", "sac.init_random_frames=10", "sac.batch_size=16", "sac.hidden=16",
             "env.num_envs=2", "env.eval_episodes=2", "env.final_eval_episodes=4", "hooks.eval_every=10",
             "hooks.log_every=10",
             "hooks.progress=false", "hooks.tensorboard=false", "output.figures=false"]


def _small(entry: str, argv: list[str], tmp: Path) -> list[str] | None:
    """``argv`` at small sizes (the command's own keys kept where they do not size the run)."""
    from learning_checks import merged

    name = Path(entry).stem
    out = f"output.dir={tmp / 'run'}"
    own_runs = any(a.startswith("runs=") for a in argv)       # a per-run list needs the command's own runs
    if name in ("sgda_cirl", "gda_cirl", "q_cirl"):
        return merged(argv, [a for a in SMALL_TRAIN if not (own_runs and a.startswith("runs="))], [out])
    if name == "sac_cirl":
        return merged(argv, [a for a in SMALL_SAC if not (own_runs and a.startswith("runs="))], [out])
    if name == "make_expert":
        return merged(argv, ["n=20", "horizon=10", f"out={tmp / 'expert'}"])
    if name == "transfer":
        return merged(argv, [f"search={tmp / 'none'}", "train.max_iter=20", "train.runs=1", out,
                             "output.figures=false"])
    if name == "sb3_retrain":
        return merged(argv, [f"search={tmp / 'none'}", "train.max_iter=20", "total_timesteps=200", "ppo.n_steps=100",
                             "ppo.batch_size=50", "dqn.learning_starts=50", "progress=false", "tensorboard=false",
                             out])
    if name == "sweep":
        small = [a for a in SMALL_TRAIN if not a.startswith("runs=")]
        return merged(argv, ["seeds=1", "engine=serial", "confirm=false", f"out={tmp / 'sweep'}"], small,
                      ["samples=2"] if any(a.startswith("random.") for a in argv) else [])
    if name == "robot_rollout":
        return [a for a in argv] + ["--max-steps", "3", "--no-bag"] if "--max-steps" not in argv else argv
    if entry == "-m cirl_rl.export":
        return [a for a in argv if not a.startswith(("out=", "--out"))] + [f"out={tmp / 'export'}"]
    return argv


UNIQUE = sorted({c: w for w, c in COMMANDS}.items(), key=lambda kv: kv[1])


@pytest.mark.slow
@pytest.mark.parametrize("command,where", UNIQUE, ids=[w for _, w in UNIQUE])
def test_a_documented_command_runs_at_small_sizes(command, where, made, tmp_path, capfd, monkeypatch):
    entry, argv = _prepared(where, command, made, tmp_path, monkeypatch)
    argv = _small(entry, argv, tmp_path)
    code, text = _run(entry, argv, capfd)
    assert code == 0, f"{where}: `{command}` at small sizes -> exit {code}: {text.strip()[-600:]}"


def _run(entry: str, argv: list[str], capfd) -> tuple[int, str]:
    """The entry point in-process, as its ``__main__`` runs it."""
    from cirl_rl.app.experiment import check_training_inputs, run_cli

    capfd.readouterr()
    code = 0
    try:
        if entry == "-m cirl_rl.export":
            from cirl_rl.export import main
            main(argv)
        else:
            name = Path(entry).stem
            spec = importlib.util.spec_from_file_location(f"docs_run_{name}", ROOT / entry)
            mod = importlib.util.module_from_spec(spec)
            sys.modules[f"docs_run_{name}"] = mod
            spec.loader.exec_module(mod)
            if name == "robot_rollout":
                code = mod.main(argv)
            elif name in ("gda_cirl", "q_cirl"):
                from sgda_cirl import main as train
                run_cli(lambda a: train(a, default_config=name), argv, check=lambda a: check_training_inputs(a, name))
            elif name in ("sgda_cirl", "sac_cirl"):
                run_cli(mod.main, argv, check=lambda a: check_training_inputs(a, name))
            else:
                run_cli(mod.main, argv, check=getattr(mod, "check", None))
    except SystemExit as e:
        code = e.code
    cap = capfd.readouterr()
    return code, cap.err + cap.out
