"""Methods: the registry and the adapters (fastvidar, predictions, sgbm, vggt, lightstereo, omnistereo).

The adapter API: :class:`Method`, :class:`GroupInput`, :class:`MethodOutput`, :func:`register_method`,
:class:`OptionType` (the type of a declared ``--option`` setting)
(see docs/extending.md for adding one, in this repository or from another installed package).
"""

from omnibench.methods.base import GroupInput, Method, MethodOutput, TimingModel  # noqa: F401
from omnibench.methods.options import OptionType  # noqa: F401
from omnibench.methods.registry import (available_methods, build_method, method_entry,  # noqa: F401
                                        register_method)

__all__ = ["GroupInput", "Method", "MethodOutput", "OptionType", "TimingModel", "available_methods", "build_method",
           "method_entry", "register_method"]
