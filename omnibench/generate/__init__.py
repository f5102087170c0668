"""omnibench.generate: dataset generation — the render job and its presets (:mod:`.job`,
:mod:`.presets`), planning (:mod:`.plan`), resume (:mod:`.resume`), the run loop (:mod:`.pipeline`),
its executors (:mod:`.executors`: local processes, Ray), the per-group shard builder
(:mod:`.shard_builder`) and the dry run (:mod:`.dryrun`). The format it writes lives in :mod:`omnibench.data`
(docs/design.md §4); nothing in :mod:`omnibench.data` imports this package at module level.
"""
