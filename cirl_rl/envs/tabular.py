"""Old import path of :mod:`cirl_rl.tabular.env` (kept for one release; import ``cirl_rl.tabular.env`` instead)."""

import sys

from cirl_rl.tabular import env as _module

sys.modules[__name__] = _module
