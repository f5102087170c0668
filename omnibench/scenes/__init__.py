"""Scene sources (docs/design.md §3, §5): procedural ``demo`` rooms, any mesh file, HM3D v0.2, 2D-3D-S.

Entry points: ``parse_scene_spec(spec, up="z") -> list[SceneRef]`` (cheap, no mesh loading) and
``load_scene(ref) -> Scene`` (world frame: metres, +Z up, meshes grouped by material). New sources
derive from ``SceneSource`` and register with ``register_scene_source`` (``omnibench.scenes.sources``;
docs/extending.md).
"""

from omnibench.scenes.base import HeaderFacts, Scene, SceneMesh
from omnibench.scenes.sources import (SceneRef, SceneSource, SpecContext, available_scene_sources,
                                      register_scene_source)
from omnibench.scenes.spec import load_scene, parse_scene_spec

__all__ = ["HeaderFacts", "Scene", "SceneMesh", "SceneRef", "SceneSource", "SpecContext", "available_scene_sources",
           "load_scene", "parse_scene_spec", "register_scene_source"]
