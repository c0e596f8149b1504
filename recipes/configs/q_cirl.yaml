# Q-CIRL (Algorithm 3, §2.5), the default: IQ-Learn's objective (eq. (2.25)) with Q_r the soft Q of a reward in the
# reward class, r_w = Phi w (soft TD, loss.q=iq_reward_head); a TD critic Q_Psi on the constraint cost; the same
# dual step on xi as SGDA-CIRL; pi = softmax((Q_r - xi^T Q_Psi) / beta), eq. (2.5), (2.24).
# Why a reward head: a free Q_r[S, A] (config=q_cirl_implicit, the thesis's form) has a reward of (s, a) that can
# hold the cost, beta log pi_E + xi Psi plus shaping for every xi >= 0, and the chi2 term picks the member of least
# norm on the expert's occupancy, which puts the avoidance into the reward (xi 0.19 against the expert's 0.972).
# The features exclude the constrained cells (states_unconstrained, as SGDA-CIRL's default), so the reward cannot
# hold Psi and xi carries the constraint. docs/results.md, "Q-CIRL's constraint as a constraint".
#   python recipes/q_cirl.py                             # this config: 10 runs on the 6x6 world, stops when converged
#   python recipes/q_cirl.py config=q_cirl_implicit      # the thesis's free Q_r
#   python recipes/q_cirl.py config=q_cirl_table_b1      # the thesis's Table B.1 values (free Q_r)
base: q_cirl_implicit
config_name: q_cirl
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
  decay: [eta_w, eta_xi]
