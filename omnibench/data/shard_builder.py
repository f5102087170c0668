"""Import alias: this module lives at :mod:`omnibench.generate.shard_builder` (see docs/design.md §2)."""

import sys

from omnibench.generate import shard_builder as _module

sys.modules[__name__] = _module
