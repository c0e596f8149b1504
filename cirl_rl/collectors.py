"""Old import path of :mod:`cirl_rl.tabular.collectors` (kept for one release; import ``cirl_rl.tabular.collectors`` instead)."""

import sys

from cirl_rl.tabular import collectors as _module

sys.modules[__name__] = _module
