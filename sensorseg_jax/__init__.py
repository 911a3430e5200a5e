"""sensorseg_jax: sensor space segmentation for mobile robot learning, in JAX.

Layers, bottom to top: params -> sensing -> scenes -> rollouts -> learning ->
methods -> experiments. A lower layer never imports a higher one.
"""
__version__ = "0.1.0"

# brax.envs.get_environment("sensorseg_soccer") after `import sensorseg_jax`, without
# importing brax here (the env registers itself when brax.envs is imported).
from sensorseg_jax.envs import install_brax_registration as _install_brax_registration  # noqa: E402

_install_brax_registration()
