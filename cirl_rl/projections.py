"""Old import path of :mod:`cirl_rl.core.projections` (kept for one release; import ``cirl_rl.core.projections`` instead)."""

import sys

from cirl_rl.core import projections as _module

sys.modules[__name__] = _module
