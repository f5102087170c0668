"""Import alias: this module lives at :mod:`omnibench.generate.pipeline` (see docs/design.md §2)."""

import sys

from omnibench.generate import pipeline as _module

sys.modules[__name__] = _module
