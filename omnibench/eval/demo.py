"""Import alias: this module lives at :mod:`omnibench.workflows.demo` (see docs/design.md §2)."""

import sys

from omnibench.workflows import demo as _module

sys.modules[__name__] = _module
