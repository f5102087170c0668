"""omnibench.train: FastViDAR training — settings (:mod:`.config`), augmentation (:mod:`.augment`),
data order (:mod:`.sampling`), processes and DDP (:mod:`.processes`), run state and checkpoints
(:mod:`.state`) and the loop (:mod:`.loop`: ``train``)."""
