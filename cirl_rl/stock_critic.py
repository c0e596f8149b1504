"""Old import path of :mod:`cirl_rl.tabular.stock_critic` (kept for one release; import ``cirl_rl.tabular.stock_critic`` instead)."""

import sys

from cirl_rl.tabular import stock_critic as _module

sys.modules[__name__] = _module
