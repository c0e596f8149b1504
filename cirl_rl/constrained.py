"""Old import path of :mod:`cirl_rl.model.constrained` (kept for one release; import ``cirl_rl.model.constrained`` instead)."""

import sys

from cirl_rl.model import constrained as _module

sys.modules[__name__] = _module
