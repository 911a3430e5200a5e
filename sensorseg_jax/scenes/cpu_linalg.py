"""Moved to `sensorseg_jax.linalg` (the lowering now applies to the whole package); this name stays."""

import sys

from sensorseg_jax import linalg as _linalg

sys.modules[__name__] = _linalg
