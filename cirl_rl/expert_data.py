"""Old import path of :mod:`cirl_rl.tabular.expert_data` (kept for one release; import ``cirl_rl.tabular.expert_data`` instead)."""

import sys

from cirl_rl.tabular import expert_data as _module

sys.modules[__name__] = _module
