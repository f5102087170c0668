"""omnibench.bench: latency — the timing protocol (:mod:`.protocol`), the ``omnibench bench`` runner
(:mod:`.runner`), the trtexec import (:mod:`.trtexec`) and the timings table (:mod:`.timings_table`).
See docs/design.md §7.

Submodules import torch and the deployment backends lazily; importing this package is cheap.
"""
