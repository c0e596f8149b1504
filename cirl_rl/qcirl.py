"""Old import path of :mod:`cirl_rl.tabular.qcirl` (kept for one release; import ``cirl_rl.tabular.qcirl`` instead)."""

import sys

from cirl_rl.tabular import qcirl as _module

sys.modules[__name__] = _module
