"""Data that ships inside the package (``omnibench/assets/``), found through :mod:`importlib.resources`,
so an installed wheel reads the same rig presets, paper reference table, scene lists and weight
hashes as a source checkout, from any working directory.

The source tree's top-level ``rigs/``, ``leaderboard/paper_reference.csv``, ``scenes/hm3d/*.txt`` and
``baselines/weights.sha256`` are the user-facing copies of these files; tests/test_packaging.py keeps
them identical (:data:`USER_FACING_COPIES`).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from omnibench.errors import OmnibenchError

#: packaged asset (relative to ``omnibench/assets``) -> its user-facing copy in the source tree
USER_FACING_COPIES = {
    "rigs": "rigs",
    "leaderboard/paper_reference.csv": "leaderboard/paper_reference.csv",
    "scenes/hm3d": "scenes/hm3d",
    "baselines/weights.sha256": "baselines/weights.sha256",
}


def asset_path(*parts: str) -> Path:
    """Filesystem path of a packaged asset, e.g. ``asset_path("rigs")``.

    omnibench is installed unpacked (a wheel or an editable install), so the package's resources
    are plain files; a zip-imported package is refused with a clear error.
    """
    ref = files("omnibench").joinpath("assets", *parts)
    if not isinstance(ref, Path):
        raise OmnibenchError(f"omnibench's packaged data {'/'.join(parts)} is inside an archive ({ref}); "
                             "install omnibench unpacked (pip install omnibench / pip install -e .)")
    return ref
