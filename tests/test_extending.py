"""``docs/extending.md``'s worked example, followed as written: its files are copied from the page into a folder
outside the package, and the page's command trains the learner they register (no edit to a shared file)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "extending.md"
SECTION = "## A learner of your own: the worked example"


def example_blocks() -> dict[str, str]:
    """``{file name: text}`` of the section's code blocks whose first line is ``# <name>.py`` or ``# <name>.yaml``."""
    text = PAGE.read_text()
    start = text.index(SECTION)
    section = text[start:text.index("\n## ", start + len(SECTION))]
    files = {}
    for body in re.findall(r"```(?:python|yaml)\n(.*?)```", section, flags=re.S):
        first, _, rest = body.partition("\n")
        m = re.fullmatch(r"# (\S+\.(?:py|yaml))", first.strip())
        if m:
            files[m.group(1)] = rest
    return files


def example_command() -> str:
    text = PAGE.read_text()
    start = text.index(SECTION)
    bash = re.search(r"```bash\n(.*?)```", text[start:], flags=re.S).group(1)
    return bash.split("#")[0].strip()


def write_example(folder: Path | None = None) -> Path:
    """The example's files in ``folder`` (default: a new temporary folder); returns it."""
    folder = Path(folder or tempfile.mkdtemp(prefix="cirl_example_"))
    for name, body in example_blocks().items():
        (folder / name).write_text(body)
    return folder


def test_the_page_holds_the_two_files_and_the_command():
    assert set(example_blocks()) == {"random_soft_q.py", "random_soft_q.yaml"}
    assert example_command().startswith("python recipes/sgda_cirl.py config=")


def test_the_worked_example_trains_from_a_folder_outside_the_package(tmp_path):
    project = tmp_path / "my_project"
    project.mkdir()
    write_example(project)
    cmd = example_command().split()
    assert cmd[:2] == ["python", "recipes/sgda_cirl.py"] and cmd[2] == "config=my_project/random_soft_q.yaml"
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": ""}
    run = subprocess.run([sys.executable, str(ROOT / cmd[1]), cmd[2], "max_iter=200", "runs=2",
                          "hooks.tensorboard=false", "hooks.progress=false", "output.figures=false",
                          "hooks.eval_every=50", f"output.dir={out}"], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["algorithm"] == "RandomQ-CIRL" and s["learner"] == "random_soft_q" and s["iterations"] == 200
    # it is the random critic: the policy is softmax(Q / beta) of a fixed table, far from the expert's occupancy
    assert min(s["occupancy_l1_exact_expert"]["per_run"]) > 0.2
    assert not any(p.name.startswith("random_soft_q") for p in (ROOT / "cirl_rl").rglob("*"))


def test_a_misnamed_plugin_names_the_key(tmp_path):
    project = write_example(tmp_path)
    (project / "random_soft_q.yaml").write_text((project / "random_soft_q.yaml").read_text()
                                                .replace("[random_soft_q.py]", "[no_such_file.py]"))
    run = subprocess.run([sys.executable, str(ROOT / "recipes" / "sgda_cirl.py"),
                          f"config={project / 'random_soft_q.yaml'}", "--check"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 2 and "'plugins'" in run.stderr and "no_such_file.py" in run.stderr, run.stderr


def test_an_entry_point_plugin_is_loaded_when_a_learner_is_looked_up(monkeypatch):
    """A distribution that declares its module in the ``cirl_rl.plugins`` group needs no ``plugins:`` key."""
    import importlib.metadata

    from cirl_rl.app import registry

    loaded = []

    class FakeEntryPoint:
        name = "mine"

        def load(self):
            loaded.append(True)
            registry.register_learner("ep_learner", "cirl_rl.tabular.build:build", display="EP", replace=True)

    def entry_points(group=None):
        return [FakeEntryPoint()] if group == registry.ENTRY_POINT_GROUP else []

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
    monkeypatch.setattr(registry, "_LOADED", set())
    monkeypatch.setattr(registry, "LEARNERS", dict(registry.LEARNERS))
    assert registry.learner("ep_learner").display == "EP" and loaded == [True]
