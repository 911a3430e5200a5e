"""Loaded by pytest before any test module."""

# `import sensorseg_jax` before a test module imports mujoco: with MUJOCO_GL=osmesa (or egl) and
# no such library, mujoco's own import would fail (see sensorseg_jax/_gl_env.py).
import sensorseg_jax  # noqa: F401
