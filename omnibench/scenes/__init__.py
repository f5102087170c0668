"""Scene sources (docs/design.md §3, §5): procedural ``demo`` rooms, any mesh file, HM3D v0.2, 2D-3D-S.

Entry points: ``parse_scene_spec(spec, up="z") -> list[SceneRef]`` (cheap, no mesh loading) and
``load_scene(ref) -> Scene`` (world frame: metres, +Z up, meshes grouped by material).
"""

from omnibench.scenes.base import Scene, SceneMesh
from omnibench.scenes.spec import SceneRef, load_scene, parse_scene_spec

__all__ = ["Scene", "SceneMesh", "SceneRef", "load_scene", "parse_scene_spec"]
