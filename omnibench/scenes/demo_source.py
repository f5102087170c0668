"""The ``demo`` scene source: omnibench's procedural rooms (``omnibench.scenes.procedural``).

``demo`` / ``demo:all`` (all 1100), ``demo:train`` (indices 0..999), ``demo:test`` (1000..1099),
``demo:N``, ``demo:A-B`` (inclusive; each scene keeps the split its index belongs to).
"""

from __future__ import annotations

import re

from omnibench.errors import InputError
from omnibench.scenes.base import Scene
from omnibench.scenes.sources import SceneRef, SpecContext, register_scene_source


@register_scene_source("demo", syntax="demo[:train|test|N|A-B]",
                       help="built-in procedural rooms (1000 train + 100 test)")
class DemoSource:
    """Procedural rooms by index; nothing on disk."""

    def resolve(self, args: str, ctx: SpecContext) -> list[SceneRef]:
        from omnibench.scenes.procedural import DEMO_NUM_SCENES, DEMO_SPLITS, demo_scene_id, demo_split_of

        rest = args.strip().lower()
        if rest in ("", "all"):
            indices = range(DEMO_NUM_SCENES)
        elif rest in DEMO_SPLITS:
            indices = DEMO_SPLITS[rest]
        elif re.fullmatch(r"\d+", rest):
            indices = [int(rest)]
        elif m := re.fullmatch(r"(\d+)-(\d+)", rest):
            a, b = int(m.group(1)), int(m.group(2))
            if b < a:
                raise InputError(f"scene spec item {ctx.item!r}: empty index range {a}-{b}")
            indices = range(a, b + 1)
        else:
            raise InputError(f"scene spec item {ctx.item!r}: expected demo, demo:train, demo:test, "
                             f"demo:N or demo:A-B (indices 0..{DEMO_NUM_SCENES - 1})")
        refs = []
        for i in indices:
            try:
                split = demo_split_of(i)
            except InputError as e:
                raise InputError(f"scene spec item {ctx.item!r}: {e}") from None
            refs.append(SceneRef("demo", demo_scene_id(i), split, f"demo:{i}", "z", {"index": i}))
        return refs

    def load(self, ref: SceneRef) -> Scene:
        from omnibench.scenes.procedural import generate_demo_scene

        return generate_demo_scene(int(ref.meta.get("index", ref.source.split(":")[-1])), ref.split)
