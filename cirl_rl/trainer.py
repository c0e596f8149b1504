"""Old import path of :mod:`cirl_rl.core.trainer` (kept for one release; import ``cirl_rl.core.trainer`` instead)."""

import sys

from cirl_rl.core import trainer as _module

sys.modules[__name__] = _module
