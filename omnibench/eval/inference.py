"""Import alias: this module lives at :mod:`omnibench.workflows.inference` (see docs/design.md §2)."""

import sys

from omnibench.workflows import inference as _module

sys.modules[__name__] = _module
