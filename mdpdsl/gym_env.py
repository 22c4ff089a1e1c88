"""Moved to :mod:`mdpdsl.interop.gym_env`; importing this module (``gymnasium.make("mdpdsl.gym_env:mdpdsl/Mdp-v0")``) still registers the id."""

from .interop.gym_env import ENV_ID, MdpEnv, make_env

__all__ = ["MdpEnv", "make_env", "ENV_ID"]
