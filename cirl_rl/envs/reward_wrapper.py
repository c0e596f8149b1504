"""Old import path of :mod:`cirl_rl.tabular.reward_wrapper` (kept for one release; import ``cirl_rl.tabular.reward_wrapper`` instead)."""

import sys

from cirl_rl.tabular import reward_wrapper as _module

sys.modules[__name__] = _module
