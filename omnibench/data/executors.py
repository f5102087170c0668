"""Import alias: this module lives at :mod:`omnibench.generate.executors` (see docs/design.md §2)."""

import sys

from omnibench.generate import executors as _module

sys.modules[__name__] = _module
