"""The tabular learners (GDA-, SGDA- and Q-CIRL): critics, losses, policy steps, the collector, estimators, the
tabular policy, expert data, the TorchRL and gymnasium envs, the evaluation hook and the builder.

Import rule (``tests/test_layout.py``): tabular imports core and model, never continuous.
"""
