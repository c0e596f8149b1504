"""The contract every registered learner keeps, checked the same way for each, the worked example of
``docs/extending.md`` included (a learner added later gets these checks for free):

* its recipe writes ``summary.json`` with the common keys (``cirl_rl.app.experiment.SUMMARY_KEYS``), its final
  ``metrics`` being the names its evaluation records, ``config.yaml``, ``checkpoint.pt`` and TensorBoard events;
* the checkpoint says what it holds, and a run resumed half-way continues from it (a tabular learner to the
  uninterrupted run's ``w`` and ``xi``, bit for bit; SAC-CIRL's replay buffer and env are not in its checkpoint, so
  its continuation is a new draw);
* early stopping works on its metrics;
* a tabular policy exports as a reward table; every learner's checkpoint is accepted by the robot's policy loader.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch

from cirl_rl.app.registry import LEARNERS, load_plugins

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "robot"))

from learning_checks import TINY_ROOM  # noqa: E402
from test_extending import write_example  # noqa: E402

EXAMPLE_DIR = write_example()                  # docs/extending.md's worked example, in a temporary folder
load_plugins([str(EXAMPLE_DIR / "random_soft_q.py")])

#: small sizes per family, on top of the learner's own smoke overrides
SMALL = {"tabular": ["expert.n_trajectories=200", "expert.horizon=30", "collector.batch_size=8"],
         "continuous": []}


def _recipe(path: str):
    spec = importlib.util.spec_from_file_location(f"_recipe_{Path(path).stem}", ROOT / path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("room") / "room.json"
    p.write_text(json.dumps(TINY_ROOM))
    return p


def _train(name: str, room: Path, out: Path, *extra: str) -> dict:
    lrn = LEARNERS[name]
    argv = [f"config={lrn.config}", f"world={room}", "runs=2", f"output.dir={out}", "hooks.progress=false",
            "output.figures=false", *SMALL[lrn.family], *lrn.smoke, *extra]
    merged = {a.split("=", 1)[0]: a for a in argv}          # the test's sizes over the learner's smoke ones
    return _recipe(lrn.recipe).main(list(merged.values()))


def test_the_registry_holds_the_builtins_and_the_worked_example():
    assert {"gda", "sgda", "q", "sac", "random_soft_q"} <= set(LEARNERS)
    assert LEARNERS["random_soft_q"].family == "tabular" and LEARNERS["sac"].family == "continuous"


@pytest.mark.parametrize("name", sorted(LEARNERS))
def test_a_learner_keeps_the_contract(name, room, tmp_path):
    from cirl_rl.app.experiment import SUMMARY_KEYS
    from cirl_rl.app.registry import learner
    from cirl_rl.core.io import torch_load
    from cirl_rl.model.checkpoint import policy_kind

    lrn = learner(name)
    out = tmp_path / "full"
    summary = _train(name, room, out, "max_iter=20", "hooks.eval_every=5", "hooks.tensorboard=true",
                     "hooks.converge=false")
    # outputs and summary
    for f in ("config.yaml", "checkpoint.pt", "summary.json"):
        assert (out / f).stat().st_size > 0, f
    assert list((out / "tensorboard").glob("events.*")), "the TensorBoard hook wrote no events"
    written = json.loads((out / "summary.json").read_text())
    assert written == json.loads(json.dumps(summary))           # the recipe returns what it wrote
    assert set(SUMMARY_KEYS) <= set(written), sorted(set(SUMMARY_KEYS) - set(written))
    assert written["learner"] == name and written["algorithm"] == lrn.display and written["iterations"] == 20
    ck = torch_load(out / "checkpoint.pt", "checkpoint")
    parts_metrics = _evaluation_names(ck, lrn)
    assert set(written["metrics"]) == set(parts_metrics) and all(len(v["per_run"]) == 2
                                                                 for v in written["metrics"].values())
    # the checkpoint says what it holds
    assert ck["learner"]["algorithm"] == name and policy_kind(ck) == ck["learner"]["policy"]
    assert list(ck["state"]["history"]["iteration"]) == [0, 5, 10, 15, 20]
    # resume half-way == uninterrupted
    half = tmp_path / "half"
    _train(name, room, half, "max_iter=10", "hooks.eval_every=5", "hooks.tensorboard=false", "hooks.converge=false")
    _train(name, room, tmp_path / "resumed", "max_iter=20", "hooks.eval_every=5", "hooks.tensorboard=false",
           "hooks.converge=false", f"resume={half / 'checkpoint.pt'}")
    a = ck["state"]
    h = torch_load(half / "checkpoint.pt", "checkpoint")["state"]
    b = torch_load(tmp_path / "resumed" / "checkpoint.pt", "checkpoint")["state"]
    assert list(b["history"]["iteration"]) == [0, 5, 10, 15, 20] and b["iteration"] == 20
    for k in parts_metrics:                 # the first half is the loaded one, not a fresh start
        torch.testing.assert_close(b["history"][k][:3], h["history"][k][:3], rtol=0, atol=0, equal_nan=True, msg=k)
    if lrn.family == "tabular":             # and a tabular learner continues bit for bit
        assert torch.equal(a["xi"], b["xi"]) and torch.equal(a["w"], b["w"])
    # early stop on the learner's own metrics
    metric = parts_metrics[0]
    stopped = _train(name, room, tmp_path / "early", "max_iter=40", "hooks.eval_every=5", "hooks.tensorboard=false",
                     "hooks.converge=false", "hooks.early_stop=true", f"hooks.early_stop_metric={metric}",
                     "hooks.early_stop_patience=2", "hooks.early_stop_tol=1e9")
    assert stopped["stop_reason"].startswith("early stop") and stopped["iterations"] < 40
    # export and the robot's policy loader
    _robot_loads(out / "checkpoint.pt", policy_kind(ck), tmp_path)


def _evaluation_names(ck: dict, lrn) -> list[str]:
    from cirl_rl.core.metric_names import CONTINUOUS_METRICS, TABULAR_METRICS

    names = CONTINUOUS_METRICS if lrn.family == "continuous" else TABULAR_METRICS
    recorded = [k for k in ck["state"]["history"] if k != "iteration"]
    assert set(recorded) == set(names), (sorted(recorded), names)
    return list(names)


def _robot_loads(path: Path, kind: str, tmp_path: Path) -> None:
    from cirl_rl_robot.policy import load_robot_policy

    from cirl_rl.continuous.policy_io import is_continuous_checkpoint, load_continuous_policy

    assert is_continuous_checkpoint(path) == (kind == "module")
    if kind == "module":
        pol = load_continuous_policy(path, run=1)
        assert pol is not None
        return
    lp = load_robot_policy(path, run=1)
    assert torch.allclose(lp.probs.sum(-1), torch.ones(()).double().expand(lp.probs.shape[0]).to(lp.probs.dtype))
    from cirl_rl.export import main as export_main

    npz, js = export_main([str(path), f"out={tmp_path / 'export'}"])
    assert npz.stat().st_size > 0 and js.stat().st_size > 0
