"""Loss modules and policy steps. Registries map config names to classes (``loss.q``, ``loss.policy``)."""

from .model_based import ExactSoftQEvaluation
from .npg import POLICY_STEPS, NPGStep, make_policy_step
from .soft_q import SoftQLoss

Q_STEPS = {"soft_td": SoftQLoss, "exact": ExactSoftQEvaluation}

__all__ = ["POLICY_STEPS", "Q_STEPS", "ExactSoftQEvaluation", "NPGStep", "SoftQLoss", "make_policy_step"]
