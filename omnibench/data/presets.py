"""Import alias: this module lives at :mod:`omnibench.generate.presets` (see docs/design.md §2)."""

import sys

from omnibench.generate import presets as _module

sys.modules[__name__] = _module
