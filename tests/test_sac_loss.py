"""``sac.loss: ensemble`` computes TorchRL's ``SACLoss`` terms: same weights and draws, same losses and gradients."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from cirl_rl.continuous.ensemble_loss import squashed_sample
from cirl_rl.continuous.networks import make_actor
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


def _pair():
    """The reference (TorchRL's SACLoss) and the ensemble loss on one actor, with the reference's critics copied
    into the ensemble (net j of run r is member j R + r)."""
    actor = make_actor(R, 4, LOW, HIGH, H, 2, torch.Generator().manual_seed(1))
    kw = dict(alpha=0.2, gamma=0.9, tau=0.1)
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
        for p in ref.loss.target_qvalue_network_params.values(True, True):
            p.add_(0.01)
    return actor, ref, ens


def _grads(params) -> list[torch.Tensor]:
    return [p.grad.clone() for p in params]


def test_ensemble_loss_matches_torchrls_sac_loss():
    actor, ref, ens = _pair()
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
