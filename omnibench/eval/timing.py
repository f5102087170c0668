"""Import alias: this module lives at :mod:`omnibench.bench.timing` (see docs/design.md §2)."""

import sys

from omnibench.bench import timing as _module

sys.modules[__name__] = _module
