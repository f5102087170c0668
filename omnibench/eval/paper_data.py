"""Which of the paper's evaluation sets a dataset is: recorded with every result row by the harness
(``paper_data``) and read by the tables (a measured row enters a paper table only on that table's data).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

#: the ``paper_data`` names: the paper's HM3D test set (Tables I-II) and 2D-3D-S zero-shot set (Table III)
PAPER_DATA = ("hm3d-test", "s2d3ds-zeroshot")


def paper_data_of(manifest: Mapping[str, Any]) -> str:
    """Which of the paper's evaluation sets a dataset is, from its manifest: ``hm3d-test`` (every
    scene from HM3D, split test), ``s2d3ds-zeroshot`` (every scene a 2D-3D-S area, rendered with the
    paper's ``s2d3ds-ring`` rig), or ``""`` (other data, e.g. the demo sets)."""
    scenes = manifest.get("scenes") or []
    if not isinstance(scenes, list) or not scenes or not all(isinstance(x, Mapping) for x in scenes):
        return ""
    kinds = {str(x.get("dataset", "")) for x in scenes}
    splits = {str(x.get("split", "")) for x in scenes}
    cfg = manifest.get("config") if isinstance(manifest.get("config"), Mapping) else {}
    if kinds == {"hm3d"} and splits == {"test"}:
        return "hm3d-test"
    if kinds == {"s2d3ds"} and Path(str(cfg.get("rig", ""))).stem == "s2d3ds-ring":
        return "s2d3ds-zeroshot"
    return ""
