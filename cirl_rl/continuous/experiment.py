"""Old import path of :mod:`cirl_rl.app.continuous_experiment` (kept for one release; import ``cirl_rl.app.continuous_experiment`` instead)."""

import sys

from cirl_rl.app import continuous_experiment as _module

sys.modules[__name__] = _module
