"""Old import path of :mod:`cirl_rl.core.tool_schema` (kept for one release; import ``cirl_rl.core.tool_schema`` instead)."""

import sys

from cirl_rl.core import tool_schema as _module

sys.modules[__name__] = _module
