"""omnibench.generate: dataset generation — the render pipeline (:mod:`.pipeline`), its executors
(:mod:`.executors`: local processes, Ray), the per-group shard builder (:mod:`.shard_builder`), the
dataset presets (:mod:`.presets`) and ``render --dry-run`` (:mod:`.dryrun`). It writes the format of
:mod:`omnibench.data` (docs/design.md §4); nothing in :mod:`omnibench.data` imports this package.
Its callers are ``omnibench render`` (:mod:`omnibench.cli.render`) and the demo
(:mod:`omnibench.workflows.demo`).
"""
