"""Old import path of :mod:`cirl_rl.tabular.policy` (kept for one release; import ``cirl_rl.tabular.policy`` instead)."""

import sys

from cirl_rl.tabular import policy as _module

sys.modules[__name__] = _module
