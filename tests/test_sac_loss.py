"""``sac.loss: ensemble`` computes TorchRL's ``SACLoss`` terms: same weights and draws, same losses and gradients."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from cirl_rl.continuous.ensemble_loss import squashed_sample
from cirl_rl.continuous.networks import EnsembleMLP, fourier_frequencies, input_boxes, make_actor
from cirl_rl.continuous.sac_losses import build_sac_loss

LOW, HIGH = torch.tensor([-0.7, -3.0]), torch.tensor([0.7, 3.0])
R, B, H = 3, 32, 8


def test_squashed_sample_is_torchrls_tanh_normal():
    from torchrl.modules import TanhNormal

    gen = torch.Generator().manual_seed(0)
    loc = 3 * torch.randn(R, B, 2, generator=gen)                 # some saturate
    scale = 0.05 + torch.rand(R, B, 2, generator=gen)
    torch.manual_seed(5)
    a_ref, lp_ref = TanhNormal(loc, scale, low=LOW, high=HIGH).rsample_and_log_prob()
    torch.manual_seed(5)
    a, lp = squashed_sample(loc, scale, LOW, HIGH)
    torch.testing.assert_close(a, a_ref)
    torch.testing.assert_close(lp, lp_ref, rtol=1e-5, atol=1e-4)
    assert (a >= LOW).all() and (a <= HIGH).all()


def _minibatch(gen: torch.Generator) -> TensorDict:
    term = torch.rand(R, B, 1, generator=gen) < 0.3
    trunc = ~term & (torch.rand(R, B, 1, generator=gen) < 0.3)      # done, not terminated: bootstraps
    return TensorDict({
        "observation": torch.randn(R, B, 4, generator=gen),
        "action": LOW + (HIGH - LOW) * torch.rand(R, B, 2, generator=gen),
        "next": {"observation": torch.randn(R, B, 4, generator=gen), "reward": torch.randn(R, B, 1, generator=gen),
                 "terminated": term, "done": term | trunc},
    }, [R, B])


def _pair(boxed: bool = False, fourier: float = 0.0):
    """The reference (TorchRL's SACLoss) and the ensemble loss on one actor, with the reference's critics copied
    into the ensemble (net j of run r is member j R + r); ``boxed``: with ``sac.normalise``'s input boxes
    (``fourier``: and ``sac.fourier``'s basis)."""
    obs_box, in_box = input_boxes(torch.tensor([-0.5, -0.5]), torch.tensor([5.5, 3.5]), LOW, HIGH, (6, 4),
                                  fourier) if boxed else (None, None)
    actor = make_actor(R, 4, LOW, HIGH, H, 2, torch.Generator().manual_seed(1), obs_box)
    kw = dict(alpha=0.2, gamma=0.9, tau=0.1, in_box=in_box)
    ref = build_sac_loss("torchrl", actor, R, 4, 2, H, 2, generator=torch.Generator().manual_seed(2), **kw)
    ens = build_sac_loss("ensemble", actor, R, 4, 2, H, 2, generator=torch.Generator().manual_seed(3), **kw)
    for src, dst in ((ref.loss.qvalue_network_params, ens.loss.qvalue),
                     (ref.loss.target_qvalue_network_params, ens.loss.target_qvalue)):
        with torch.no_grad():
            for i, layer in enumerate(dst.layers):
                for name in ("weight", "bias"):
                    t = src["module", "layers", str(i), name]                         # [2, R, ...]
                    getattr(layer, name).copy_(t.reshape(2 * R, *t.shape[2:]))
    with torch.no_grad():                                          # targets apart from the critics, as in training
        for p in ens.loss.target_qvalue.parameters():
            p.add_(0.01)
        for key, p in ref.loss.target_qvalue_network_params.items(True, True):
            if key[-1] in ("weight", "bias"):                       # not the input boxes
                p.add_(0.01)
    return actor, ref, ens


def _grads(params) -> list[torch.Tensor]:
    return [p.grad.clone() for p in params]


@pytest.mark.parametrize("boxed, fourier", [(False, 0.0), (True, 0.0), (True, 1.0)])
def test_ensemble_loss_matches_torchrls_sac_loss(boxed, fourier):
    actor, ref, ens = _pair(boxed, fourier)
    td = _minibatch(torch.Generator().manual_seed(4))
    out = {}
    for name, parts in (("ref", ref), ("ens", ens)):
        for p in parts.q_params + parts.actor_params:
            p.grad = None
        torch.manual_seed(7)
        lq, _ = parts.loss.qvalue_v2_loss(td.clone())
        lq.backward()
        gq = _grads(parts.q_params)
        torch.manual_seed(8)
        la, meta = parts.loss.actor_loss(td.clone())
        for p in parts.q_params:
            p.grad = None
        la.backward()
        assert all(p.grad is None or p.grad.abs().sum() == 0 for p in parts.q_params), "actor term moved the critics"
        out[name] = (lq.detach(), gq, la.detach(), _grads(parts.actor_params), meta["log_prob"])
    (lq_r, gq_r, la_r, ga_r, lp_r), (lq_e, gq_e, la_e, ga_e, lp_e) = out["ref"], out["ens"]
    torch.testing.assert_close(lq_e, lq_r, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(la_e, la_r, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(lp_e, lp_r, rtol=1e-5, atol=1e-5)
    for g_e, g_r in zip(ga_e, ga_r):
        torch.testing.assert_close(g_e, g_r, rtol=1e-4, atol=1e-6)
    for g_e, g_r in zip(gq_e, gq_r):                                 # [2R, ...] against [2, R, ...]
        torch.testing.assert_close(g_e, g_r.reshape(g_e.shape), rtol=1e-4, atol=1e-6)


def test_ensemble_soft_update_is_softupdates_rule():
    _, ref, ens = _pair()
    with torch.no_grad():
        for p in ens.q_params:
            p.add_(1.0)
        for p in ref.q_params:
            p.add_(1.0)
    ref.target.step()
    ens.target.step()
    for i, layer in enumerate(ens.loss.target_qvalue.layers):
        for name in ("weight", "bias"):
            t = ref.loss.target_qvalue_network_params["module", "layers", str(i), name]
            torch.testing.assert_close(getattr(layer, name), t.reshape(getattr(layer, name).shape))
    assert not any(p.requires_grad for p in ens.loss.target_qvalue.parameters())


@pytest.mark.parametrize("name", ["ensemble", "torchrl"])
def test_each_loss_trains_the_trainer(name, tmp_path):
    """``sac.loss`` swaps the loss from the config: the critics and the actor move."""
    import json

    from learning_checks import TINY_ROOM, sac_trainer

    world = tmp_path / "tiny.json"
    world.write_text(json.dumps(TINY_ROOM))
    tr, _ = sac_trainer(world, tmp_path / "out", f"sac.loss={name}", "max_iter=40", "sac.init_random_frames=16",
                        "sac.batch_size=16", "hooks.eval_every=1000", "output.figures=false")
    critic = tr.critic
    q0 = [p.detach().clone() for p in critic.q_params]
    a0 = [p.detach().clone() for p in critic.actor_params]
    tr.run()
    assert any(not torch.equal(p, q) for p, q in zip(critic.q_params, q0))
    assert any(not torch.equal(p, q) for p, q in zip(critic.actor_params, a0))
    assert critic.actor_params[0] is next(iter(tr.policy.parameters()))            # the collector's actor is trained


def test_unknown_loss_is_a_config_error():
    from cirl_rl.app.registry import check_config
    from cirl_rl.core.config import ConfigError, load_config

    with pytest.raises(ConfigError, match="sac.loss"):
        check_config(load_config("sac_cirl", ["sac.loss=fused"]))


def test_input_box_maps_the_room_and_the_action_box_to_the_unit_box():
    obs_box, in_box = input_boxes(torch.tensor([-0.5, -0.5]), torch.tensor([5.5, 3.5]), LOW, HIGH)
    corner = torch.tensor([5.5, -0.5, -1.0, 1.0, 0.7, -3.0])
    torch.testing.assert_close((corner - in_box[0]) / in_box[1], torch.tensor([1.0, -1.0, -1.0, 1.0, 1.0, -1.0]))
    torch.testing.assert_close(in_box[0][:4], obs_box[0])
    gen = torch.Generator().manual_seed(0)
    boxed = EnsembleMLP(R, 6, 1, H, 2, gen, *in_box)
    plain = EnsembleMLP(R, 6, 1, H, 2)
    plain.load_state_dict({k: v for k, v in boxed.state_dict().items() if not k.startswith("in_")})
    x = torch.randn(R, 5, 6)
    torch.testing.assert_close(boxed(x), plain((x - in_box[0]) / in_box[1]))
    torch.testing.assert_close(boxed.forward_detached(x), boxed(x))
    with pytest.raises(ValueError, match="in_scale"):
        EnsembleMLP(R, 6, 1, H, 2, None, in_box[0], -in_box[1])


def test_fourier_frequencies_reach_the_grids_nyquist_on_each_axis():
    f = fourier_frequencies((16, 31), 1.0)
    assert f.shape == (2, 8 + 16)
    kx, ky = f[0][f[0] > 0] / torch.pi, f[1][f[1] > 0] / torch.pi
    torch.testing.assert_close(kx, torch.arange(1.0, 9.0))
    torch.testing.assert_close(ky, torch.arange(1.0, 17.0))
    assert not ((f[0] > 0) & (f[1] > 0)).any()                     # each column is one axis
    # the finest x wave has a period of two cells of [-1, 1]: 2 / 8 = 2 * (2 / 16)
    assert float(2 / kx.max()) == pytest.approx(2 * 2 / 16)
    assert fourier_frequencies((6, 6), 0.5).shape == (2, 2 + 2)
    assert fourier_frequencies((6, 6), 0.0).shape == (2, 0)


def test_fourier_basis_is_appended_to_the_mapped_input():
    """``sac.fourier``: the first layer reads ``[z, sin(z B), cos(z B)]`` of the mapped input ``z``."""
    obs_box, in_box = input_boxes(torch.tensor([-0.5, -0.5]), torch.tensor([5.5, 3.5]), LOW, HIGH, (6, 4), 1.0)
    freq = in_box[2]
    assert freq.shape == (6, 3 + 2) and not freq[2:].any()         # on the position only, not heading or action
    torch.testing.assert_close(obs_box[2], freq[:4])
    four = EnsembleMLP(R, 6, 1, H, 2, torch.Generator().manual_seed(0), *in_box)
    assert four.layers[0].weight.shape == (R, 6 + 2 * 5, H)
    plain = EnsembleMLP(R, 6 + 2 * 5, 1, H, 2)
    plain.load_state_dict({k: v for k, v in four.state_dict().items() if not k.startswith("in_")})
    x = torch.randn(R, 5, 6)
    z = (x - in_box[0]) / in_box[1]
    torch.testing.assert_close(four(x), plain(torch.cat([z, torch.sin(z @ freq), torch.cos(z @ freq)], -1)))
    torch.testing.assert_close(four.forward_detached(x), four(x))
    with pytest.raises(ValueError, match="in_freq"):
        EnsembleMLP(R, 6, 1, H, 2, None, None, None, freq)
    with pytest.raises(ValueError, match="in_freq"):
        EnsembleMLP(R, 6, 1, H, 2, None, in_box[0], in_box[1], freq[:4])


def test_cell_embedding_adds_one_learned_row_per_grid_cell():
    """``sac.cell_embedding``: zero at the start (the plain MLP), the env's cell of the raw position picks the row,
    and a minibatch's gradient reaches the rows of its cells alone."""
    import json

    from learning_checks import TINY_ROOM

    from cirl_rl.continuous.build import network_inputs
    from cirl_rl.continuous.unicycle import UnicycleEnv, UnicycleParams
    from cirl_rl.model.world import world_from_dict

    env = UnicycleEnv(world_from_dict(json.loads(json.dumps(TINY_ROOM)), source="tiny"), UnicycleParams(), (1, 1))
    g = env.geometry
    obs_map, in_map = network_inputs(g, LOW, HIGH, True, 0.0, True)
    assert "cells" in obs_map and "cells" in in_map
    gen = torch.Generator().manual_seed(0)
    emb = EnsembleMLP(R, 6, 1, H, 2, gen, **in_map)
    plain = EnsembleMLP(R, 6, 1, H, 2, None, in_map["in_centre"], in_map["in_scale"])
    plain.load_state_dict({k: v for k, v in emb.state_dict().items() if not k.startswith("cell_")})
    S = int(g.shape[0] * g.shape[1])
    assert emb.cell_embed.shape == (R, S, H) and not emb.cell_embed.any()
    lo, hi = g.lo.to(torch.float32), g.hi.to(torch.float32)
    xy = lo + (hi - lo) * torch.rand(R, 7, 2, generator=gen)
    x = torch.cat([xy, torch.randn(R, 7, 4, generator=gen)], -1)
    torch.testing.assert_close(emb(x), plain(x))
    cells = emb.cell_of(xy)
    assert torch.equal(cells, g.cell_index(xy))
    emb(x).sum().backward()
    touched = emb.cell_embed.grad.abs().sum(-1) > 0                      # [R, S]
    for r in range(R):
        assert set(touched[r].nonzero().flatten().tolist()) == set(cells[r].tolist())
    with torch.no_grad():
        emb.cell_embed[:, int(cells[0, 0])] += 1.0
    moved = (emb(x) - plain(x)).abs().squeeze(-1) > 0
    assert torch.equal(moved, cells == cells[0, 0])


def test_fourier_without_the_box_is_a_config_error():
    from cirl_rl.app.registry import check_config
    from cirl_rl.core.config import ConfigError, load_config

    with pytest.raises(ConfigError, match="sac.fourier"):
        check_config(load_config("sac_cirl", ["sac.fourier=1", "sac.normalise=false"]))


def test_checkpoints_with_and_without_the_input_box_drive_as_trained(tmp_path):
    """``sac.normalise`` on (the default) and off: the checkpoint's actor acts as the trainer's."""
    import json

    import numpy as np
    from learning_checks import TINY_ROOM, sac_trainer
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from cirl_rl.continuous.policy_io import load_continuous_policy
    from cirl_rl.continuous.unicycle import observation_from_pose

    world = tmp_path / "tiny.json"
    world.write_text(json.dumps(TINY_ROOM))
    poses = torch.tensor([[0.1, 0.05, 0.3], [0.4, 0.2, -2.0]])
    for flag, fourier, emb in (("true", 0, "false"), ("false", 0, "false"), ("true", 1, "true"), ("false", 0, "true")):
        out = tmp_path / f"out_{flag}_{fourier}_{emb}"
        tr, _ = sac_trainer(world, out, f"sac.normalise={flag}", f"sac.fourier={fourier}",
                            f"sac.cell_embedding={emb}", "max_iter=30", "sac.init_random_frames=16",
                            "sac.batch_size=16", "hooks.eval_every=1000", "hooks.checkpoint_every=0",
                            "output.figures=false", "env.final_eval_episodes=2")
        tr.run()
        net = tr.policy.module[0].module[0]
        assert net.normalised == (flag == "true") and net.fourier == (fourier > 0) and net.embedded == (emb == "true")
        if net.embedded:
            assert net.cell_embed.abs().sum() > 0                        # it trained
        pol = load_continuous_policy(out / "checkpoint.pt", run=1)
        obs = observation_from_pose(poses).expand(tr.R, 2, 4).contiguous()
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            a = tr.policy(TensorDict({"observation": obs}, [tr.R, 2]))["action"][1]
        np.testing.assert_allclose(pol.act(poses.numpy()), a.double().numpy(), rtol=1e-5, atol=1e-6)
