"""mixreplay: mixing human demonstrations with self-exploration in experience replay."""

from mixreplay.env.registration import register_envs

__version__ = "0.1.0"

register_envs()

__all__ = ["__version__"]
