"""Continuous control: the unicycle in a world's room, its tracking expert, and SAC-CIRL.

The same CIRL loop (:mod:`cirl_rl.core.trainer`) runs here with other modules and losses: the critic is
TorchRL's ``SACLoss`` Q term, the policy update its actor term, and the estimator returns the same
``phi_pi[R, D]`` and ``c_pi[R, K]`` expectations, from sampled episodes, that the tabular dual steps
(:mod:`cirl_rl.core.dual`) consume.
"""
