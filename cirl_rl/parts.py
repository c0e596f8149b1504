"""Old import path of :mod:`cirl_rl.core.parts` (kept for one release; import ``cirl_rl.core.parts`` instead)."""

import sys

from cirl_rl.core import parts as _module

sys.modules[__name__] = _module
