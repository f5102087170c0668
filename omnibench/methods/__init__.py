"""Methods: the registry and the adapters (fastvidar, predictions, sgbm, vggt, lightstereo, omnistereo)."""

from omnibench.methods.base import GroupInput, Method, MethodOutput  # noqa: F401
from omnibench.methods.registry import available_methods, build_method, register_method  # noqa: F401
