"""cirl-rl: constrained inverse reinforcement learning on PyTorch and TorchRL.

The package is layered (see docs/concepts.md):

* ``world`` -> ``cmdp``: geometry and the tabular CMDP tensors;
* exact side: ``exact``, ``constrained``, ``metrics`` (knows ``P``);
* sampling side: ``envs``, ``collectors``, ``estimation``, ``demos`` (does not);
* learning: ``modules``, ``objectives``, ``hooks``, ``trainer``, ``config``, ``checkpoint``.
"""

__version__ = "0.1.0"
