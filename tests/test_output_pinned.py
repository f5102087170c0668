"""A default render decodes to exactly the content it had when this hash was recorded.

Any change to scene generation, rig sampling, placement, the renderer or the codecs that alters what
a user gets from ``omnibench render`` with default settings changes this hash; such a change must be
deliberate and re-pin it here, saying why in the commit.
"""

import hashlib

import numpy as np

from omnibench.cli import main as cli
from omnibench.data.reader import open_dataset

PINNED_SHA256 = "e640a1ee470f0be67e280254d2c92bd4f873b85777e837af17b01c32728d302e"


def decoded_content_sha256(path) -> str:
    """sha256 over group ids, decoded RGB (uint8), range depth (float32), T_world_cam and FOVs."""
    h = hashlib.sha256()
    for g in sorted(open_dataset(path), key=lambda g: g.group_id):
        h.update(g.group_id.encode())
        for v in g.views:
            h.update(np.ascontiguousarray(v.rgb, np.uint8).tobytes())
            h.update(np.ascontiguousarray(v.depth, np.float32).tobytes())
        h.update(np.ascontiguousarray(g.T_world_cam, np.float64).tobytes())
        h.update(np.asarray(g.fov_deg, np.float64).tobytes())
    return h.hexdigest()


def test_default_render_content_is_pinned(tmp_path):
    out = tmp_path / "ds"
    assert cli(["render", "--scenes", "demo:0,demo:1", "--groups-per-scene", "2", "--height", "32",
                "--seed", "3", "--no-progress", "--out", str(out)]) == 0
    assert decoded_content_sha256(out) == PINNED_SHA256
