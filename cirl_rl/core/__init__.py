"""The core every learner plugs into: the loop, its contracts, hooks, dual steps, projections, averaging, the step
schedule, the config schema and loader, and file I/O.

Import rule (``tests/test_layout.py``): core imports nothing else of the package. See ``docs/extending.md``.
"""
