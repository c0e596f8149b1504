"""Old import path of :mod:`cirl_rl.tabular.objectives` and :mod:`cirl_rl.core.dual` (kept for one release)."""

from cirl_rl.tabular.objectives import *  # noqa: F403
from cirl_rl.tabular.objectives import __all__  # noqa: F401
