"""sensorseg_jax: sensor space segmentation for mobile robot learning, in JAX.

Layers, bottom to top: params -> sensing -> scenes -> rollouts -> learning ->
methods -> experiments. A lower layer never imports a higher one.
"""
__version__ = "0.1.0"
