"""How far OmniStereo's fisheye inputs move between ``--option input=resampled`` and ``input=native``.

OmniStereo's network needs a CUDA GPU, so its scores need one too; its input adapter does not. On a
dataset rendered with ``render --native`` this prepares every group both ways and compares the four
fisheyes: which source each native view took (``native`` as rendered, or ``native-resampled``), and
the mean absolute difference (uint8 levels, inside the FOV) between the native image and the ERP view
resampled into the *same* camera (``erp_to_camera`` with the native model), so that the difference
is the resampling's alone, not a different focal length.

    python benchmarks/bench_native_inputs.py --data D [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def compare_group(gi) -> dict:
    """Per group: the native path's sources and the ERP-vs-native difference per view."""
    from omnibench.geometry.resample import erp_to_camera
    from omnibench.methods.omnistereo import OmniStereoMethod

    native = OmniStereoMethod(lambda i: None, input="native").prepare(gi)
    resampled = OmniStereoMethod(lambda i: None, fisheye_size=gi.native[0].camera.width).prepare(gi)
    mae = []
    for s, nat in enumerate(gi.native):
        img, ok = erp_to_camera(gi.rgb[s], nat.camera)
        inside = ok & nat.valid
        mae.append(float(np.abs(img.astype(int) - nat.rgb.astype(int))[inside].mean()))
    return {"group": gi.group_id, "sources": native.sources, "mae_levels": mae,
            "resampled_size": resampled.images[0].shape[:2], "native_size": native.images[0].shape[:2]}


def main(argv=None) -> int:
    from omnibench.data.reader import open_dataset
    from omnibench.eval.protocol import make_group_input

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True)
    p.add_argument("--json")
    args = p.parse_args(argv)
    rows = [compare_group(make_group_input(g)) for g in open_dataset(args.data).iter_groups()]
    maes = np.array([m for r in rows for m in r["mae_levels"]])
    sources = sorted({s for r in rows for s in r["sources"]})
    print(f"{len(rows)} groups: native sources {sources}; native vs ERP-resampled in the native camera: "
          f"mean abs diff median {np.median(maes):.2f}, range {maes.min():.2f}-{maes.max():.2f} levels")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=list))
    return 0


if __name__ == "__main__":
    sys.exit(main())
