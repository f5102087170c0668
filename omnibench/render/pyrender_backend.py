"""pyrender backend: six 90° cube faces per view, resampled to ERP (independent cross-check).

Frames and units: poses ``T_world_cam`` map the OpenCV camera frame to the Z-up world (metres).
Each cube face is an OpenCV-frame pinhole looking along ±x/±y/±z of the camera; pyrender's camera
is OpenGL (+y up, looking along -z), hence ``T_world_gl = T_world_cam @ R_cam_face @ diag(1, -1, -1)``.
Every ERP pixel takes the face its ray ``erp.ray_grid`` points into most and the **nearest** face
pixel (no blending of near and far surfaces at silhouettes or seams); pyrender returns z-depth along
the face axis, converted to range with the sampled face pixel's own ray: range = z·‖(x/z, y/z, 1)‖.
Colour is the unlit texture/base/vertex colour (``RenderFlags.FLAT``), nearest-sampled too.

The face size defaults to ``ceil(2 · 2H/π)``: a face pixel at the face centre (the coarsest) then
spans at most half an ERP pixel, so the ERP is not undersampled, and the nearest face pixel's ray is
at most a quarter ERP pixel off the ERP ray (that offset is this backend's range error on slanted
surfaces: ~0.1-0.3% median at H = 64, less at larger H).

Headless OpenGL: ``PYOPENGL_PLATFORM`` (``osmesa`` default, ``egl`` if asked) is set before OpenGL is
imported; numpy 2 lost ``np.infty``, which pyrender 0.1.45 still uses, so it is restored first.
"""

from __future__ import annotations

import math
import os
from typing import Sequence

import numpy as np

from omnibench.errors import DependencyError, InputError
from omnibench.geometry import erp
from omnibench.render.base import RenderConfig, RenderedView
from omnibench.render.postprocess import finish_views, validate_config, validate_poses
from omnibench.scenes.base import Scene

FACE_OVERSAMPLING = 2.0  # face pixels per ERP pixel at the face centre
Z_NEAR = 0.01  # metres; anything closer than this to a camera is clipped (placement keeps far more)

_GL_FROM_CV = np.diag([1.0, -1.0, -1.0])


def _face_rotations() -> np.ndarray:
    """[6, 3, 3] R_cam_face: columns are the face's OpenCV axes in the camera frame (+x,-x,+y,-y,+z,-z)."""
    out = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            z = np.zeros(3)
            z[axis] = sign
            y = np.array([0.0, 1.0, 0.0]) if axis != 1 else np.array([0.0, 0.0, sign])
            x = np.cross(y, z)
            out.append(np.stack([x, y, z], axis=1))
    return np.stack(out)


FACE_ROTATIONS = _face_rotations()


def default_face_size(height: int) -> int:
    """Cube face side (pixels) so that the ERP of ``height`` rows is not undersampled (see module doc)."""
    return int(math.ceil(FACE_OVERSAMPLING * 2.0 * height / math.pi))


def cube_lookup(height: int, face: int):
    """For every ERP pixel: face index [H, W], face row/col [H, W] (nearest), and the z -> range factor
    ‖(x/z, y/z, 1)‖ of that face pixel's centre ray [H, W] (float32)."""
    g = erp.ray_grid(height).astype(np.float64)                       # [H, W, 3] camera frame
    local = np.einsum("fji,hwj->fhwi", FACE_ROTATIONS, g)             # ray in each face frame
    fidx = np.argmax(local[..., 2], axis=0)                           # face the ray points into most
    loc = np.take_along_axis(local, fidx[None, ..., None], axis=0)[0]
    xn, yn = loc[..., 0] / loc[..., 2], loc[..., 1] / loc[..., 2]
    col = np.clip(np.floor((xn + 1.0) * 0.5 * face), 0, face - 1).astype(np.int64)
    row = np.clip(np.floor((yn + 1.0) * 0.5 * face), 0, face - 1).astype(np.int64)
    xc = (col + 0.5) / face * 2.0 - 1.0
    yc = (row + 0.5) / face * 2.0 - 1.0
    factor = np.sqrt(xc * xc + yc * yc + 1.0).astype(np.float32)
    return fidx, row, col, factor


def import_pyrender(platform: str | None = None):
    """Import pyrender for headless use (OSMesa default, EGL when asked); DependencyError if impossible."""
    platform = platform or os.environ.get("PYOPENGL_PLATFORM") or "osmesa"
    if platform not in ("osmesa", "egl"):
        raise InputError(f"pyrender platform must be 'osmesa' or 'egl', got {platform!r}")
    os.environ.setdefault("PYOPENGL_PLATFORM", platform)
    if os.environ["PYOPENGL_PLATFORM"] != platform:
        raise DependencyError(f"PYOPENGL_PLATFORM={os.environ['PYOPENGL_PLATFORM']} is already set; the pyrender "
                              f"backend was asked for {platform!r} (OpenGL picks its platform once per process)")
    if not hasattr(np, "infty"):
        np.infty = np.inf  # pyrender 0.1.45 still uses the alias numpy 2 removed
    try:
        import pyrender
    except Exception as e:  # ImportError, or OpenGL's own errors when libOSMesa/libEGL is missing
        raise DependencyError(
            f"the pyrender backend cannot start ({type(e).__name__}: {e}). Install it with "
            "`pip install pyrender==0.1.45 PyOpenGL==3.1.10` (PyOpenGL >= 3.1.5 for OSMesa) and the system "
            "library: `apt-get install libosmesa6` (PYOPENGL_PLATFORM=osmesa) or `libegl1 libegl-mesa0` (egl)") from e
    return pyrender


def _single_context_program_cache(pr):
    """A shader cache for one GL context keyed by shader files + defines only.

    pyrender's own cache keys programs by ``OpenGL.contextdata.getContext()``; under OSMesa that
    returns a fresh pointer object that never compares equal, so every primitive's shaders were
    recompiled on every render (measured: ~75% of the render time). An OffscreenRenderer owns
    exactly one context, so the context needs no place in the key.
    """
    from pyrender.shader_program import ShaderProgram, ShaderProgramCache

    class _Cache(ShaderProgramCache):
        def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
            defines = defines or {}
            files = tuple(f for f in (vertex_shader, fragment_shader, geometry_shader) if f is not None)
            key = (files, tuple(sorted(defines.items())))
            if key not in self._program_cache:
                paths = [os.path.join(self.shader_dir, f) for f in files] + [None] * (3 - len(files))
                self._program_cache[key] = ShaderProgram(vertex_shader=paths[0], fragment_shader=paths[1],
                                                         geometry_shader=paths[2], defines=defines)
            return self._program_cache[key]

    return _Cache()


class PyrenderRenderer:
    """Cube-map ERP renderer on pyrender (OSMesa/EGL, CPU llvmpipe or a GPU)."""

    name = "pyrender"

    def __init__(self, scene: Scene, platform: str | None = None, face_size: int | None = None):
        pr = import_pyrender(platform)
        self._pr = pr
        self.scene_id = scene.scene_id
        self._face_size = face_size
        self._scene = pr.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[1.0, 1.0, 1.0])
        n = 0
        for m in scene.meshes:
            if m.num_triangles == 0:
                continue
            V = np.asarray(m.vertices, dtype=np.float32)
            F = np.asarray(m.faces, dtype=np.int64)
            if not np.all(np.isfinite(V)):
                raise InputError(f"mesh {m.name!r} of scene {scene.scene_id!r} has non-finite vertices")
            kw = {}
            if m.texture is not None and m.uv is not None:
                tex = np.asarray(m.texture)
                if tex.ndim == 2:
                    tex = np.repeat(tex[..., None], 3, axis=2)
                texture = pr.Texture(source=np.ascontiguousarray(tex[..., :3].astype(np.uint8)), source_channels="RGB",
                                     sampler=pr.Sampler(magFilter=0x2601, minFilter=0x2601))  # GL_LINEAR, no mipmaps
                material = pr.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0], baseColorTexture=texture,
                                                        doubleSided=True)
                kw["texcoord_0"] = np.asarray(m.uv, dtype=np.float32)
            else:
                if m.vertex_colors is not None:
                    kw["color_0"] = np.asarray(m.vertex_colors, dtype=np.float32)[:, :3] / 255.0
                    base = [1.0, 1.0, 1.0, 1.0]
                else:
                    base = [c / 255.0 for c in m.base_color] + [1.0]
                material = pr.MetallicRoughnessMaterial(baseColorFactor=base, doubleSided=True)
            prim = pr.Primitive(positions=V, indices=F, material=material, **kw)
            self._scene.add(pr.Mesh([prim]))
            n += len(F)
        if n == 0:
            raise InputError(f"scene {scene.scene_id!r} ({scene.source or scene.dataset}) has no triangles to render")
        self.num_triangles = n
        self._renderer = None
        self._renderer_size = None
        self._lookups: dict[tuple[int, int], tuple] = {}

    def _get_renderer(self, size: int):
        if self._renderer is None or self._renderer_size != size:
            if self._renderer is not None:
                self._renderer.delete()
            try:
                self._renderer = self._pr.OffscreenRenderer(size, size)
                inner = getattr(self._renderer, "_renderer", None)
                if inner is not None and hasattr(inner, "_program_cache"):
                    inner._program_cache = _single_context_program_cache(self._pr)
            except Exception as e:
                raise DependencyError(f"pyrender could not create an offscreen context ({type(e).__name__}: {e}); "
                                      "install libosmesa6 (osmesa) or libegl-mesa0 (egl)") from e
            self._renderer_size = size
        return self._renderer

    def render(self, T_world_cam: Sequence[np.ndarray], config: RenderConfig = RenderConfig(),
               seed: int = 0) -> list[RenderedView]:
        """Render one whole-sphere ERP view per pose (camera OpenCV -> world Z-up, metres).

        Returns RGB uint8, range float32 (m, 0 = invalid) and the valid mask; ``seed`` drives only the
        optional depth noise. ``config.spp`` > 1 and ``config.normals`` are Mitsuba-only (InputError).
        """
        validate_config(config)
        if config.spp != 1 or config.normals:
            raise InputError("the pyrender backend renders one colour sample per pixel and no normals: "
                             "use --renderer mitsuba for --spp > 1 or --normals")
        T = validate_poses(T_world_cam)
        S, H = T.shape[0], int(config.height)
        if S == 0:
            return []
        F = self._face_size or default_face_size(H)
        key = (H, F)
        if key not in self._lookups:
            self._lookups[key] = cube_lookup(H, F)
        fidx, row, col, factor = self._lookups[key]
        pr = self._pr
        renderer = self._get_renderer(F)
        cam = pr.PerspectiveCamera(yfov=math.pi / 2.0, aspectRatio=1.0, znear=Z_NEAR,
                                   zfar=float(config.max_range) * 1.01 + 1.0)
        node = self._scene.add(cam, pose=np.eye(4))
        flags = pr.RenderFlags.FLAT | pr.RenderFlags.SKIP_CULL_FACES
        depth = np.zeros((S, H, 2 * H), dtype=np.float32)
        rgb = np.zeros((S, H, 2 * H, 3), dtype=np.uint8)
        try:
            for s in range(S):
                colors = np.empty((6, F, F, 3), dtype=np.uint8)
                zs = np.empty((6, F, F), dtype=np.float32)
                for f in range(6):
                    pose = np.eye(4)
                    pose[:3, :3] = T[s, :3, :3] @ FACE_ROTATIONS[f] @ _GL_FROM_CV
                    pose[:3, 3] = T[s, :3, 3]
                    self._scene.set_pose(node, pose)
                    c, z = renderer.render(self._scene, flags=flags)
                    colors[f] = c[..., :3]
                    zs[f] = z
                z = zs[fidx, row, col]
                depth[s] = z * factor          # z = 0 (no hit) stays 0
                rgb[s] = colors[fidx, row, col]
        finally:
            self._scene.remove_node(node)
        return finish_views(depth, rgb, config, seed)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.delete()
            self._renderer = None
