"""Old import path of :mod:`cirl_rl.model.cmdp` (kept for one release; import ``cirl_rl.model.cmdp`` instead)."""

import sys

from cirl_rl.model import cmdp as _module

sys.modules[__name__] = _module
