"""Old import path of :mod:`cirl_rl.core.schema` (kept for one release; import ``cirl_rl.core.schema`` instead)."""

import sys

from cirl_rl.core import schema as _module

sys.modules[__name__] = _module
