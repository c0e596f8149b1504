# Q-CIRL with a reward of the state alone (the thesis's open problem, §4.2.2 and chapter 5): a linear reward
# head r_w = Phi w on state features, trained by the IQ-Learn objective (eq. 2.25) with Q_r the soft Q of r_w
# (soft TD), Q_Psi by TD on the cost, and pi = softmax((Q_r - xi^T Q_Psi) / beta) (eq. 2.24). docs/results.md
# records what was tried.
base: q_cirl
config_name: q_cirl_state_only
reward:
  features: states_unconstrained   # the SGDA-CIRL default's state features, so the two compare
loss:
  q: iq_reward_head
  q_kwargs: {}
dual:
  reward: iq_chi2
  reward_kwargs:
    alpha: 50.0              # the chi2 coefficient of IQ-Learn's objective on the reward head
optim:
  eta_q: 0.6                 # soft TD on Q_r (visit-normalised)
  eta_w: 0.3
  decay: [eta_w, eta_xi]
