"""``render --dry-run``: check a render job without rendering, and estimate its bytes, time and memory.

It loads the rig and asks each scene's source for its header facts (``SceneSource.header_facts``:
for mesh files the GLB/glTF JSON chunk and image headers, OBJ face count + MTL + texture headers,
PLY header; ``omnibench.scenes.headers``) without building any scene, so it fails (InputError
naming the file) on what the render would fail on before any geometry is processed: a rig that
does not load, a missing or malformed mesh file, a Basis/KTX2 or Draco/meshopt glTF, a missing MTL
or texture, a texture that is not an image, a file without triangles. Procedural scenes (the demo
rooms, a plugin's non-file scenes) have no file to read and building one takes about a second:
they are costed as the largest demo room, and their counts are marked ``estimated``.

Estimates, from per-scene costs (triangles, decoded texel bytes) and constants measured on the
2-vCPU machine of benchmarks/RESULTS.md ("Paper-scale scenes" and "Dry-run estimates"):

* bytes: per view, ``B/pixel(H) * H * 2H`` with the measured bytes per pixel of a whole shard at ERP
  height H (stored-PNG colour + EXR depth cells after Parquet's zstd, row metadata included),
  interpolated in log H, + a per-shard and a manifest constant. Within 25% of the written size for
  demo and mesh scenes (tests/test_dry_run.py checks it). With ``--native``, per view also
  ``B/pixel(h) * w * h`` for its native camera of ``w x h`` pixels (:func:`native_pixels`): a native
  pixel is costed like an ERP pixel at that height.
* time (single-core-equivalent seconds): per scene ``load + build`` from its triangles and texel
  bytes, per group the render + encode rate per megapixel of views (+ placement, from the
  triangles, for mesh-file scenes); native pixels count as ERP pixels (one ray cast, colour and
  depth encoded each).
* memory of one render worker: a fixed interpreter + libraries part, 3 bytes per texel of its
  largest scene's atlas plus the texture decodes in flight, and bytes per triangle (scene
  arrays, renderer copies, BVH). ``--workers`` x that above the machine's RAM is a warning.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field

# -- measured constants (see the module docstring) --------------------------------------------
# bytes per view pixel of whole shards (4-view groups, 4 groups/shard), demo + textured mesh mean
_BYTES_PER_PIXEL = {
    "half": ((16, 6.12), (32, 4.56), (64, 3.90), (128, 3.21), (256, 2.49), (512, 1.78)),
    "float32": ((16, 8.60), (32, 7.24), (64, 6.85), (128, 6.48), (256, 5.95), (512, 5.30)),
}
_SHARD_OVERHEAD_BYTES = 0          # Parquet footers: inside the rates above (4 groups a shard)
_MANIFEST_BYTES = 3_000
_CPU_S_PER_MEGAPIXEL = 0.25          # render + placement + encode, per megapixel of views
_SCENE_FIXED_S = 0.3
# mesh-file scenes: placement (ray casts against the scene) per group, core-seconds, fitted on the
# paper-scale scenes (0.15 s at 1 M triangles, 0.24 s at 5 M); the demo rate above includes it
_PLACE_S_PER_GROUP = 0.12
_PLACE_S_PER_GROUP_PER_MTRI = 0.025
_S_PER_TEXEL_BYTE = 1.0e-8           # PIL decode (PNG) into the atlas, per decoded RGB byte, one thread
_S_PER_TRIANGLE = 1.56e-6            # parse + Mitsuba mesh + BVH (fitted on the two paper-scale scenes)
_WORKER_FIXED_BYTES = 423_000_000    # interpreter + libraries + load transients (fitted, see _BYTES_PER_TRIANGLE)
_ATLAS_BYTES_PER_TEXEL_BYTE = 1.0    # the texel atlas stores 3 bytes a texel, as decoded
# renderer tables + Embree BVH + placement's ray batches; the scene's own arrays are dropped once the
# renderer holds its copy (fitted with _WORKER_FIXED_BYTES on the peak RSS of `omnibench render` on the
# two paper-scale scenes of benchmarks/bench_paper_scale.py: 1073 MB and 1310-1328 MB)
_BYTES_PER_TRIANGLE = 110
_DECODE_IN_FLIGHT = 3                # transient copies per texture being decoded
_PROCEDURAL_LOAD_S = 0.65            # a scene with no file: the demo rooms' build time


@dataclass
class SceneCost:
    """What one scene costs, read from its file headers (``triangles`` counts faces; n-gons count once).
    ``estimated``: a procedural scene, not read: ``triangles`` and the texture figures are the
    largest demo room's, not this scene's."""

    scene_id: str
    dataset: str
    source: str
    num_groups: int
    triangles: int
    textures: int
    texel_bytes: int            # decoded RGB bytes of its distinct textures (after --texture-max-size)
    largest_texture_bytes: int
    file_bytes: int
    load_seconds: float         # estimated load + renderer build, single core
    worker_bytes: int           # estimated peak RSS of a worker holding this scene
    estimated: bool = False

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class DryRunPlan:
    """Everything ``render --dry-run`` reports (``to_dict()`` is its JSON form)."""

    out: str
    num_scenes: int
    num_groups: int
    num_shards: int
    rig: str
    views_per_group: int
    height: int
    width: int
    renderer: str
    depth_dtype: str
    seed: int
    groups_per_shard: int
    workers: int
    texture_max_size: int | None
    bytes_per_group: float
    bytes: float                # estimated bytes written (shards + manifest)
    cpu_seconds: float
    wall_seconds: float         # cpu_seconds over this machine's CPUs (a worker's renders use every CPU)
    worker_bytes: int           # the largest scene's estimated worker peak RSS
    machine_bytes: int | None   # this machine's physical memory
    triangles_total: int
    texel_bytes_total: int
    scenes_estimated: int = 0   # procedural scenes whose triangles/texels are estimates (SceneCost.estimated)
    native: bool = False        # --native: each view's own camera image and depth are written too
    native_sizes: list[list[int]] = field(default_factory=list)   # per view [W, H] of its native camera
    native_bytes_per_group: float = 0.0    # the native views' part of bytes_per_group
    warnings: list[str] = field(default_factory=list)
    scenes: list[SceneCost] = field(default_factory=list)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["scenes"] = [s.to_dict() for s in self.scenes]
        return d


def machine_memory_bytes() -> int | None:
    """Physical memory of this machine (bytes), or None when the OS does not say."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def bytes_per_pixel(height: int, depth_dtype: str) -> float:
    """Measured shard bytes per view pixel at ERP height ``height`` (log-linear between the
    measured heights, the nearest end outside them)."""
    table = _BYTES_PER_PIXEL[depth_dtype]
    if height <= table[0][0]:
        return table[0][1]
    if height >= table[-1][0]:
        return table[-1][1]
    for (h0, b0), (h1, b1) in zip(table, table[1:]):
        if h0 <= height <= h1:
            t = (math.log(height) - math.log(h0)) / (math.log(h1) - math.log(h0))
            return b0 + t * (b1 - b0)
    return table[-1][1]


def native_pixels(rig, render) -> list[tuple[int, int]]:
    """Per view (width, height) in pixels of its native image under ``render`` (a RenderConfig):
    the rig's calibrated camera models at ``native_scale``, FOV-only cameras ``native_size``
    square (``omnibench.render.native.native_cameras``; the sizes do not depend on the sampled
    FOVs, so one sample of the rig gives them). Empty without ``render.native``."""
    if not render.native:
        return []
    import numpy as np

    from omnibench.render.native import native_cameras

    spec = rig.sample(np.random.default_rng(0))
    return [(int(c.width), int(c.height)) for c in native_cameras(spec.models, spec.fov_deg, render)]


# -- the plan -----------------------------------------------------------------------------------

def dry_run(plan) -> DryRunPlan:
    """Check ``plan`` (a ``RenderPlan``) and estimate it; raises InputError on what would fail."""
    from omnibench.scenes.sources import scene_source
    from omnibench.scenes.texture_image import fit_size

    job = plan.job
    rig = plan.rig                        # loaded by the plan: a rig that does not load failed there
    views = int(getattr(rig, "num_cameras", 0) or len(getattr(rig, "cameras", []) or []) or 4)
    max_size = job.textures.texture_max_size
    h, w = job.render.height, 2 * job.render.height
    native = native_pixels(rig, job.render)
    native_bytes = sum(nw * nh * bytes_per_pixel(nh, job.depth_dtype) for nw, nh in native)
    per_group = views * h * w * bytes_per_pixel(h, job.depth_dtype) + native_bytes
    mpix = (views * h * w + sum(nw * nh for nw, nh in native)) / 1e6
    costs = []
    for s in plan.scenes:
        hd = scene_source(s.ref.dataset).header_facts(s.ref)
        sizes = [fit_size(tw, th, max_size) for tw, th in hd.texture_sizes]
        texel = sum(3 * a * b for a, b in sizes)
        largest = max((3 * a * b for a, b in sizes), default=0)
        if hd.file_bytes == 0:
            load_s = _PROCEDURAL_LOAD_S
        else:
            load_s = _SCENE_FIXED_S + texel * _S_PER_TEXEL_BYTE + hd.triangles * _S_PER_TRIANGLE
        worker = int(_WORKER_FIXED_BYTES + texel * _ATLAS_BYTES_PER_TEXEL_BYTE + _DECODE_IN_FLIGHT * largest
                     + hd.triangles * _BYTES_PER_TRIANGLE)
        costs.append(SceneCost(s.scene_id, s.dataset, s.source, s.num_groups, hd.triangles, len(sizes), texel,
                               largest, hd.file_bytes, load_s, worker, estimated=hd.estimated))
    cpu = sum(c.load_seconds + c.num_groups * (mpix * _CPU_S_PER_MEGAPIXEL + (
        _PLACE_S_PER_GROUP + _PLACE_S_PER_GROUP_PER_MTRI * c.triangles / 1e6 if c.file_bytes else 0.0))
        for c in costs)
    worker_bytes = max(c.worker_bytes for c in costs)
    machine = machine_memory_bytes()
    warnings = []
    if machine is not None and job.workers * worker_bytes > machine:
        fit = max(1, machine // worker_bytes)
        gb = 2 ** 30
        warnings.append(f"--workers {job.workers} x ~{worker_bytes / gb:.1f} GB per worker (largest scene) = "
                        f"{job.workers * worker_bytes / gb:.1f} GB exceeds this machine's "
                        f"{machine / gb:.1f} GB of RAM: use --workers {fit} or less, or --texture-max-size")
    from omnibench.generate.plan import MAX_SHARDS

    if len(plan.shards) > MAX_SHARDS:
        warnings.append(f"{len(plan.shards)} shards planned: a render is refused above {MAX_SHARDS} shards (the "
                        f"manifest lists every shard); lower --groups-per-scene or raise --groups-per-shard")
    total = per_group * plan.num_groups + _SHARD_OVERHEAD_BYTES * len(plan.shards) + _MANIFEST_BYTES
    return DryRunPlan(
        out=str(job.out), num_scenes=len(plan.scenes), num_groups=plan.num_groups, num_shards=len(plan.shards),
        rig=str(job.rig), views_per_group=views, height=h, width=w, renderer=job.renderer,
        depth_dtype=job.depth_dtype, seed=job.seed, groups_per_shard=job.groups_per_shard, workers=job.workers,
        texture_max_size=max_size, bytes_per_group=per_group, bytes=total, cpu_seconds=cpu,
        wall_seconds=cpu / max(1, os.cpu_count() or 1), worker_bytes=worker_bytes, machine_bytes=machine,
        triangles_total=sum(c.triangles for c in costs), texel_bytes_total=sum(c.texel_bytes for c in costs),
        scenes_estimated=sum(c.estimated for c in costs), native=bool(job.render.native),
        native_sizes=[[nw, nh] for nw, nh in native], native_bytes_per_group=native_bytes,
        warnings=warnings, scenes=costs)
