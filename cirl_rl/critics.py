"""Old import path of :mod:`cirl_rl.tabular.critics` (kept for one release; import ``cirl_rl.tabular.critics`` instead)."""

import sys

from cirl_rl.tabular import critics as _module

sys.modules[__name__] = _module
