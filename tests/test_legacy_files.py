"""Files written before the package was laid out in layers still load, with the same contents.

``tests/data/legacy_0_1/`` holds what commit b57d306 (the flat package) wrote: SGDA-CIRL and Q-CIRL checkpoints
(2 runs, 300 iterations), a SAC-CIRL checkpoint (1 run, 60 iterations) and 20 demonstrations of the 6x6 world
(``recipes/make_expert.py n=20``). ``reference.json`` is what that commit's loaders read from them.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

DATA = Path(__file__).resolve().parent / "data" / "legacy_0_1"
REF = json.loads((DATA / "reference.json").read_text())


@pytest.mark.parametrize("name", ["sgda", "q"])
def test_a_tabular_checkpoint_loads_with_its_contents(name):
    from cirl_rl.core.io import torch_load
    from cirl_rl.model.checkpoint import load_checkpoint, policy_kind

    ck = load_checkpoint(DATA / f"{name}_checkpoint.pt")
    ref = REF[name]
    assert ck.iteration == ref["iteration"]
    assert float(ck.reward.double().sum()) == ref["reward_sum"]
    policy_sum = float((ck.policy.double() * torch.arange(ck.policy.shape[-1])).sum())
    assert policy_sum == ref["policy_sum"]
    assert ck.xi.double().flatten().tolist() == ref["xi"]
    assert policy_kind(torch_load(DATA / f"{name}_checkpoint.pt", "checkpoint")) == "table"   # no `learner` field


def test_the_old_import_paths_read_them_too():
    from cirl_rl.checkpoint import load_checkpoint  # the shim
    from cirl_rl.model import checkpoint

    assert load_checkpoint is checkpoint.load_checkpoint
    assert load_checkpoint(DATA / "sgda_checkpoint.pt").iteration == REF["sgda"]["iteration"]


def test_demonstrations_load_with_their_contents():
    from cirl_rl.model.demos import load_demonstrations

    d = load_demonstrations(DATA / "demos.pt")
    assert list(d.td.batch_size) == REF["demos"]["shape"]
    assert float(d.td["observation"].double().sum()) == REF["demos"]["obs_sum"]


def test_a_sac_checkpoint_drives_the_robot_loader_and_resumes_its_kind():
    from cirl_rl.continuous.policy_io import is_continuous_checkpoint, load_continuous_policy
    from cirl_rl.core.io import InputError
    from cirl_rl.model.checkpoint import load_checkpoint

    path = DATA / "sac_checkpoint.pt"
    assert is_continuous_checkpoint(path)
    assert type(load_continuous_policy(path)).__name__ == REF["sac"]["type"]
    with pytest.raises(InputError, match="SAC-CIRL checkpoint"):
        load_checkpoint(path)
    assert not is_continuous_checkpoint(DATA / "sgda_checkpoint.pt")


def test_a_legacy_checkpoint_resumes(tmp_path):
    """The SGDA-CIRL checkpoint continues from iteration 300 under today's trainer."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "recipes"))
    from sgda_cirl import main

    s = main(["runs=2", "max_iter=320", f"resume={DATA / 'sgda_checkpoint.pt'}", "hooks.tensorboard=false",
              "hooks.progress=false", "output.figures=false", f"output.dir={tmp_path}"])
    assert s["iterations"] == 320
