"""What a user runs: the learner registry, experiments (set-up, outputs, summaries), sweeps and the tools' command
lines.

Import rule (``tests/test_layout.py``): app may import anything of the package.
"""
