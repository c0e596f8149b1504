# GDA-CIRL (Algorithm 1, §2.3): model-based gradient descent-ascent with NPG, L2 ball.
base: sgda_cirl
config_name: gda_cirl
algorithm: gda
occupancy: exact
average: 0.0
dtype: float64
max_iter: 20000
loss:
  q: exact
optim:
  schedule: constant
  eta_w: 0.05
projection:
  kind: l2_ball
  radius: 1.4142135623730951
