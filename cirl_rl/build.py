"""Old import path of :mod:`cirl_rl.tabular.build` (kept for one release; import ``cirl_rl.tabular.build`` instead)."""

import sys

from cirl_rl.tabular import build as _module

sys.modules[__name__] = _module
