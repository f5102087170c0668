"""Which of the paper's evaluation sets a dataset is: recorded with every result row by the harness
(``paper_data``) and read by the tables (a measured row enters a paper table only on that table's data).
"""

from __future__ import annotations

from typing import Any, Mapping

#: the ``paper_data`` names: the paper's HM3D test set (Tables I-II) and 2D-3D-S zero-shot set (Table III)
PAPER_DATA = ("hm3d-test", "s2d3ds-zeroshot")


def paper_data_of(manifest: Mapping[str, Any]) -> str:
    """Which of the paper's evaluation sets a dataset is, from its manifest: ``""`` unless every scene
    is of one source, then that source's answer (``SceneSource.paper_data`` from the splits and the
    rig): ``hm3d-test`` (HM3D, split test), ``s2d3ds-zeroshot`` (2D-3D-S areas rendered with the
    paper's ``s2d3ds-ring`` rig), ``""`` for other data (e.g. the demo sets)."""
    from omnibench.scenes.sources import recorded_source

    scenes = manifest.get("scenes") or []
    if not isinstance(scenes, list) or not scenes or not all(isinstance(x, Mapping) for x in scenes):
        return ""
    kinds = {str(x.get("dataset", "")) for x in scenes}
    if len(kinds) != 1:
        return ""
    splits = {str(x.get("split", "")) for x in scenes}
    cfg = manifest.get("config") if isinstance(manifest.get("config"), Mapping) else {}
    return recorded_source(kinds.pop()).paper_data(splits, str(cfg.get("rig", "")))
