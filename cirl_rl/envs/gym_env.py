"""Old import path of :mod:`cirl_rl.tabular.gym_env` (kept for one release; import ``cirl_rl.tabular.gym_env`` instead)."""

import sys

from cirl_rl.tabular import gym_env as _module

sys.modules[__name__] = _module
