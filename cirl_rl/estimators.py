"""Old import path of :mod:`cirl_rl.tabular.estimators` (kept for one release; import ``cirl_rl.tabular.estimators`` instead)."""

import sys

from cirl_rl.tabular import estimators as _module

sys.modules[__name__] = _module
