"""Register ``mdpdsl/Mdp-v0`` with Gymnasium as soon as both packages are imported, without importing Gymnasium.

``import mdpdsl`` calls :func:`install`: if Gymnasium is already imported the
id is registered at once; otherwise a one-shot import hook registers it right
after Gymnasium's own ``__init__`` has run, whenever (and if ever) something
imports it.  Without Gymnasium installed the hook does nothing, and
``import mdpdsl`` never pays for importing Gymnasium.  (Gymnasium 1.x no
longer loads environment plugins from entry points, so a hook is the cheap way.)

The entry point is a string, so registering imports nothing of mdpdsl's
environment either; :mod:`mdpdsl.interop.gym_env` is imported by
``gymnasium.make``.
"""

from __future__ import annotations

import sys
import warnings

__all__ = ["ENV_ID", "ENTRY_POINT", "register", "install"]

#: The Gymnasium id of the environment.
ENV_ID = "mdpdsl/Mdp-v0"

#: What ``gymnasium.make(ENV_ID, ...)`` calls.
ENTRY_POINT = "mdpdsl.interop.gym_env:make_env"


def register(gym) -> None:
    """Register :data:`ENV_ID` in the Gymnasium module ``gym`` (nothing if it is there already)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point=ENTRY_POINT, disable_env_checker=False)


def _register_quietly(gym) -> None:
    # A Gymnasium whose registry API changed must not make ``import gymnasium`` itself fail.
    try:
        register(gym)
    except Exception as exc:  # noqa: BLE001 - reported, and the import goes on
        warnings.warn(f"mdpdsl could not register {ENV_ID} with Gymnasium: {exc}", RuntimeWarning, stacklevel=2)


# The import protocol is duck-typed: plain classes, since importing importlib.abc would cost every
# ``import mdpdsl`` ~9 ms (it imports importlib.resources).
class _RegisteringLoader:
    """Gymnasium's own loader, followed by the registration."""

    def __init__(self, loader):
        self._loader = loader

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module) -> None:
        self._loader.exec_module(module)
        _register_quietly(module)

    def __getattr__(self, name):  # resource readers, get_source, ...: the real loader's
        return getattr(self._loader, name)


class _GymnasiumHook:
    """Finds ``gymnasium`` like the other finders would, with a loader that registers after executing it."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "gymnasium":
            return None
        import importlib.util

        _uninstall()  # one shot; also keeps find_spec below from finding this hook again
        spec = importlib.util.find_spec(fullname)
        if spec is None or spec.loader is None:
            return None  # not installed: the import fails as it would have
        spec.loader = _RegisteringLoader(spec.loader)
        return spec


def _uninstall() -> None:
    sys.meta_path[:] = [f for f in sys.meta_path if not isinstance(f, _GymnasiumHook)]


def install() -> None:
    """Make ``mdpdsl/Mdp-v0`` available to ``gymnasium.make`` once Gymnasium is imported (see the module docstring)."""
    gym = sys.modules.get("gymnasium")
    if gym is not None and hasattr(gym, "registry"):
        _register_quietly(gym)
        return
    if not any(isinstance(f, _GymnasiumHook) for f in sys.meta_path):
        sys.meta_path.insert(0, _GymnasiumHook())
