"""Import alias: this module lives at :mod:`omnibench.bench.trtexec` (see docs/design.md §2)."""

import sys

from omnibench.bench import trtexec as _module

sys.modules[__name__] = _module
