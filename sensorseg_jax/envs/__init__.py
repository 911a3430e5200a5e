"""brax environments of this package: `sensorseg_soccer` (see `envs.brax_soccer`) and
`sensorseg_paper` (the fast paper scene, see `envs.paper_brax`).

Cheap to import: brax is not loaded here. `install_brax_registration()` (called by
`import sensorseg_jax`) registers the env with brax as soon as `brax.envs` exists, at
once if it is already imported, else right after it is, so that
`brax.envs.get_environment("sensorseg_soccer")` works in either import order. The
registered factory imports the env module (and builds the MJX scene) only when called.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys

ENV_NAME = "sensorseg_soccer"
PAPER_ENV_NAME = "sensorseg_paper"


def make_env(**kwargs):
    """brax's factory for `sensorseg_soccer`: `SensorsegSoccer(**kwargs)`."""
    from sensorseg_jax.envs.brax_soccer import SensorsegSoccer

    return SensorsegSoccer(**kwargs)


def make_paper_env(**kwargs):
    """brax's factory for `sensorseg_paper`: `PaperBraxEnv(**kwargs)`."""
    from sensorseg_jax.envs.paper_brax import PaperBraxEnv

    return PaperBraxEnv(**kwargs)


def register(brax_envs) -> None:
    brax_envs.register_environment(ENV_NAME, make_env)
    brax_envs.register_environment(PAPER_ENV_NAME, make_paper_env)


class _AfterBraxEnvs(importlib.abc.MetaPathFinder):
    """Finds `brax.envs` with the other finders, then registers once it has executed."""

    def find_spec(self, name, path=None, target=None):
        if name != "brax.envs":
            return None
        sys.meta_path.remove(self)  # one shot; also keeps the lookup below from recursing
        spec = importlib.util.find_spec(name)
        loader = getattr(spec, "loader", None)
        if loader is not None and hasattr(loader, "exec_module"):
            exec_module = loader.exec_module

            def exec_and_register(module):
                exec_module(module)
                register(module)

            loader.exec_module = exec_and_register
        return spec


def install_brax_registration() -> None:
    if "brax.envs" in sys.modules:
        register(sys.modules["brax.envs"])
    elif not any(isinstance(f, _AfterBraxEnvs) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterBraxEnvs())


def __getattr__(name):
    if name in ("SensorsegSoccer", "obs_vector"):
        from sensorseg_jax.envs import brax_soccer

        return getattr(brax_soccer, name)
    raise AttributeError(name)


__all__ = [
    "ENV_NAME",
    "PAPER_ENV_NAME",
    "make_env",
    "make_paper_env",
    "register",
    "install_brax_registration",
    "SensorsegSoccer",
]
