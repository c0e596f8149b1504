# The state-only Q-CIRL (the thesis's open problem, §4.2.2 and chapter 5) is now the default Q-CIRL: this name
# is kept so that earlier commands and sweeps still run (python recipes/q_cirl.py config=q_cirl_state_only).
base: q_cirl
config_name: q_cirl_state_only
