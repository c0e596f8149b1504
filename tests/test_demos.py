import pytest
import torch

from cirl_rl.app.experiment import sample_demonstrations
from cirl_rl.model import exact
from cirl_rl.model.demos import DemoWorldMismatchError, load_demonstrations, save_demonstrations
from cirl_rl.model.world import world_from_dict


def test_round_trip_and_world_check(cmdp6, world6, tmp_path):
    pi = exact.soft_value_iteration(cmdp6.P, cmdp6.r, cmdp6.gamma, 0.1).pi
    td = sample_demonstrations(cmdp6, pi, 20, horizon=30, seed=0)
    p = save_demonstrations(tmp_path / "d.pt", td, world6, config={"beta": 0.1}, expert={"pi": pi})
    d = load_demonstrations(p, world6)
    assert d.n_trajectories == 20 and d.config["beta"] == 0.1
    for k in ("observation", "action", ("next", "observation"), ("next", "terminated"), "mask", "step_count"):
        assert torch.equal(d.td.get(k), td.get(k))
    torch.testing.assert_close(d.expert["pi"], pi)
    assert d.world.fingerprint() == world6.fingerprint()

    other = world_from_dict({**world6.to_dict(), "noise": 0.2})
    with pytest.raises(DemoWorldMismatchError) as e:
        load_demonstrations(p, other)
    msg = str(e.value)
    assert str(p) in msg and "noise" in msg and "make_expert.py" in msg


def test_not_a_demos_file(tmp_path):
    p = tmp_path / "x.pt"
    torch.save({"hello": 1}, p)
    with pytest.raises(ValueError, match="not a cirl-rl demonstrations file"):
        load_demonstrations(p)
    p.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="cannot be read"):
        load_demonstrations(p)
