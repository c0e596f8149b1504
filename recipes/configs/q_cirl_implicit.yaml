# Q-CIRL as the thesis writes it (Algorithm 3, §2.5): IQ-Learn's chi2 objective on a free Q_r[S, A], whose reward
# is implicit (eq. (2.23)), a TD critic Q_Psi on the constraint cost, and the same dual step on xi as SGDA-CIRL.
# pi = softmax((Q_r - xi^T Q_Psi) / beta), eq. (2.5), (2.24). It imitates the expert (occupancy L1 0.012), but its
# reward of (s, a) can hold the cost, so xi is not learned (0-0.33 against the expert's 0.972) and the reward does not
# transfer where the obstacles move (docs/results.md, "Q-CIRL's constraint as a constraint"); the default
# (config=q_cirl) learns a reward in the reward class instead.
#   python recipes/q_cirl.py config=q_cirl_implicit      # this config: 10 runs on the 6x6 world
#   python recipes/q_cirl.py config=q_cirl_table_b1      # the thesis's Table B.1 values
base: sgda_cirl
config_name: q_cirl_implicit
algorithm: q
loss:
  q: iq_learn
  policy: soft_policy_iteration   # pi = softmax(Q / beta) of Q = Q_r - xi^T Q_Psi (eq. 2.5, 2.24)
  constraint_q: td                # Q_Psi by TD under pi (eq. 2.29-2.31), on the policy + exploring batch
  q_kwargs:
    divergence: chi2
    alpha: 0.5               # the chi2 coefficient phi(x) = x - x^2 / (4 alpha)
    second_term: value_expert
    use_targets: true        # V(s') held constant, eq. (2.28)
    mixture: false
    absorbing: self_loop     # exits as absorbing states, so Q_r at the exits is learned (no zero-value bias)
optim:
  eta_q: 4.0                 # IQ-Learn step on Q_r (eq. 2.33); the expectations are normalised per run
  decay: [eta_xi]
dual:
  reward: none               # the reward is implicit in Q_r (eq. 2.23)
