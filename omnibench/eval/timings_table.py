"""Import alias: this module lives at :mod:`omnibench.bench.timings_table` (see docs/design.md §2)."""

import sys

from omnibench.bench import timings_table as _module

sys.modules[__name__] = _module
