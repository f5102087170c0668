"""omnibench.generate: dataset generation — the render pipeline (:mod:`.pipeline`), its executors
(:mod:`.executors`: local processes, Ray), the per-group shard builder (:mod:`.shard_builder`) and the
dataset presets (:mod:`.presets`). The format it writes lives in :mod:`omnibench.data`
(docs/design.md §4); nothing in :mod:`omnibench.data` imports this package at module level.
"""
