"""omnibench: omnidirectional multi-fisheye RGB-D dataset generation, FastViDAR, and a benchmark suite.

The library never prints or exits; ``omnibench.cli`` is the thin command-line front end.
"""

__version__ = "0.1.0"

from omnibench.errors import OmnibenchError  # noqa: E402,F401
