# Q-CIRL with a reward of the state alone (the thesis's open problem, §4.2.2 and chapter 5): a linear reward
# head r_w = Phi w on state features, trained by the IQ-Learn objective (eq. 2.25) with Q_r the soft Q of r_w
# (soft TD), Q_Psi by TD on the cost, and pi = softmax((Q_r - xi^T Q_Psi) / beta) (eq. 2.24). docs/results.md
# records what was tried.
base: q_cirl
config_name: q_cirl_state_only
average: 0.0005             # the running mean of the iterates, as SGDA-CIRL's default
reward:
  features: states_unconstrained   # the SGDA-CIRL default's state features, so the two compare
loss:
  q: iq_reward_head
  q_kwargs: {}
dual:
  reward: iq_chi2
  reward_kwargs:
    divergence: plain        # phi(x) = x: chi2's expert-weighted ridge biases the reward (alpha 50: reward
    alpha: 50.0              # distance 0.72 at 20k, plain 0.10; docs/results.md), alpha is used with chi2
optim:
  eta_q: 0.6                 # soft TD on Q_r (visit-normalised)
  eta_w: 0.3
  decay: [eta_w, eta_xi]
