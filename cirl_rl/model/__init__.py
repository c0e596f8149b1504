"""The problem and its scoring: worlds, the tabular CMDP, exact and constrained solvers, metrics, features, the
linear reward and constraint modules, checkpoints, reward export, transfer, demonstrations and their formats, and
figures.

Import rule (``tests/test_layout.py``): model imports core only.
"""
