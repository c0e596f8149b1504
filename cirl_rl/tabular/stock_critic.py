"""A third learner from stock TorchRL parts: the worked example of ``docs/extending.md``.

``loss.q=dqn`` trains the tabular ``Q[R, S, A]`` with TorchRL's own ``DQNLoss`` on the learned Lagrangian
reward that the loop writes into ``("next", "reward")`` (``collector.write_reward=true``, eq. (2.3)). Its
target is the hard Bellman optimality target ``r + gamma max_a' Q(s', a')`` (the ``beta -> 0`` limit of
eq. (2.6)); the policy step (``loss.policy``) reads ``Q`` as it reads the soft critic's, and the dual steps,
estimator and averager are the loop's. Nothing in the trainer changes: this module is a Q module (a
``QValueActor`` over the table), a loss, a critic and one registry entry.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict.nn import TensorDictModule

from ..core.config import Config, ConfigError
from ..model.modules import TabularSoftQ
from .critics import CRITICS, BuildContext, CriticSpec, TableCritic, make_qvalue

__all__ = ["StockLossCritic", "TableActionValues"]


class TableActionValues(torch.nn.Module):
    """``observation[R, ...] -> action_value[R, ..., A]``: the rows of a tabular ``Q[R, S, A]``, run by run."""

    def __init__(self, qvalue: TabularSoftQ):
        super().__init__()
        self.qvalue = qvalue

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        Q = self.qvalue.Q
        R, _, A = Q.shape
        idx = observation.reshape(R, -1, 1).expand(-1, -1, A)
        return torch.gather(Q, 1, idx).reshape(*observation.shape, A)


class StockLossCritic(TableCritic):
    """One SGD step (``optim.eta_q``) of a stock TorchRL loss per iteration, on the batch with the learned
    reward in ``("next", "reward")``; every ``loss_*`` / ``loss`` entry it returns is summed and logged."""

    etas = ("eta_q",)
    needs_autograd = True

    def __init__(self, qvalue: TabularSoftQ, loss, eta_q: float):
        self.qvalue, self.loss = qvalue, loss
        self.optim = torch.optim.SGD(qvalue.parameters(), lr=float(eta_q))

    def set_eta(self, name: str, value: float) -> None:
        if name != "eta_q":
            raise KeyError(name)
        self.optim.param_groups[0]["lr"] = value

    def update(self, batch, expert=None) -> dict[str, Any]:
        with torch.enable_grad():
            self.optim.zero_grad(set_to_none=True)
            out = self.loss(batch)
            total = sum(v for k, v in out.items() if k.startswith("loss"))
            total.backward()
            self.optim.step()
        return {k: v.detach() for k, v in out.items() if k.startswith("loss") and v.numel() == 1}



def _build(ctx: BuildContext) -> StockLossCritic:
    from torchrl.data import Categorical
    from torchrl.modules import QValueActor
    from torchrl.objectives import DQNLoss

    qvalue = make_qvalue(ctx)
    values = TensorDictModule(TableActionValues(qvalue), in_keys=["observation"], out_keys=["action_value"])
    actor = QValueActor(values, in_keys=["observation"], spec=Categorical(ctx.cmdp.n_actions),
                        action_space="categorical")
    loss = DQNLoss(actor, action_space="categorical", delay_value=False, **ctx.cfg.loss.q_kwargs)
    loss.make_value_estimator(gamma=ctx.cmdp.gamma)
    return StockLossCritic(qvalue, loss, ctx.cfg.optim.eta_q)


def _check(cfg: Config) -> None:
    if not cfg.collector.write_reward:
        raise ConfigError("config key 'collector.write_reward' must be true for loss.q=dqn: TorchRL's DQNLoss reads "
                          "the learned reward from ('next', 'reward')")


CRITICS["dqn"] = CriticSpec(_build, check=_check)
