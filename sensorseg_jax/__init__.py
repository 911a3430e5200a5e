"""sensorseg_jax: sensor space segmentation for mobile robot learning, in JAX.

Layers, bottom to top: params -> sensing -> scenes -> rollouts -> learning ->
methods -> experiments. A lower layer never imports a higher one.
"""
__version__ = "0.1.0"

# XLA CPU flag defaults (only when XLA_FLAGS is unset): before anything starts XLA.
from sensorseg_jax import _xla  # noqa: E402

_xla.apply_default_flags()

# Before anything imports mujoco: MUJOCO_GL=osmesa without libOSMesa must not break `import mujoco`.
from sensorseg_jax import _gl_env  # noqa: E402

_gl_env.guard()

# Small Cholesky / triangular / LU factorisations as XLA ops on CPU: jaxlib 0.10's batched
# LAPACK kernels can deadlock the CPU thread pool (see sensorseg_jax/linalg.py).
from sensorseg_jax import linalg as _linalg  # noqa: E402

_linalg.install()

# brax.envs.get_environment("sensorseg_soccer") after `import sensorseg_jax`, without
# importing brax here (the env registers itself when brax.envs is imported).
from sensorseg_jax.envs import install_brax_registration as _install_brax_registration  # noqa: E402

_install_brax_registration()
