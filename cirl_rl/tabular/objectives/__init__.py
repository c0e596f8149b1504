"""Loss modules and policy steps. Registries map config names to classes (``loss.q``, ``loss.policy``)."""

from .constraint_q import ConstraintQLoss
from .iq_learn import IQLearnLoss, recovered_reward
from .model_based import ExactSoftQEvaluation
from .npg import POLICY_STEPS, NPGStep, make_policy_step
from .soft_q import SoftQLoss

Q_STEPS = {"soft_td": SoftQLoss, "exact": ExactSoftQEvaluation}

__all__ = ["POLICY_STEPS", "Q_STEPS", "ConstraintQLoss", "ExactSoftQEvaluation", "IQLearnLoss", "NPGStep", "SoftQLoss",
           "make_policy_step", "recovered_reward"]
