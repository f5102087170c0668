"""Scene sources: the registry behind ``NAME:ARGS`` scene-spec items (docs/design.md §9).

A scene source turns the ``ARGS`` of a spec item into :class:`SceneRef` records (cheap: it may
list folders and check files, never load a mesh) and loads one ref into a :class:`Scene`::

    @register_scene_source("mydata", syntax="mydata:ROOT", help="my scans")
    class MyData:
        def resolve(self, args: str, ctx: SpecContext) -> list[SceneRef]: ...
        def load(self, ref: SceneRef) -> Scene: ...

The registered builder takes no argument and returns the source (a class is such a builder).
Built-in sources: ``demo`` (``omnibench.scenes.demo_source``), ``mesh``
(``omnibench.scenes.mesh_source``), ``hm3d``, ``s2d3ds``; installed packages add theirs through the
``omnibench.scene_sources`` entry-point group. A source may also define
``continues(token) -> bool``: True when a bare comma item (``area_5`` in
``s2d3ds:ROOT:area_1,area_5``) continues its ARGS instead of starting a new item.
"""

from __future__ import annotations

import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol

from omnibench.errors import InputError
from omnibench.registry import Entry, Registry
from omnibench.scenes.base import Scene

UP_AXES = ("z", "y")

#: The split of the groups of a source that assigns none (``mesh:``). Not ``all``: Hugging Face
#: ``datasets`` reserves that name for the union of the splits, and the leaderboard writes ``all``
#: for an evaluation over every group.
UNSPLIT = "unsplit"
#: Split names Hugging Face ``datasets`` accepts (its ``datasets.naming._split_re``); ``all`` is
#: refused apart, in any case.
_SPLIT_NAME = re.compile(r"\w+(\.\w+)*")


def check_split_name(split: object, where: str) -> None:
    """Raise InputError unless ``split`` can label groups: a string of word characters, optionally
    dot-separated (``train``, ``test``, ``val``, ``unsplit``), and not ``all`` in any case, so the
    dataset card's split names load with ``datasets.load_dataset(DIR)`` and ``eval --split`` finds them."""
    if not isinstance(split, str) or not _SPLIT_NAME.fullmatch(split):
        raise InputError(f"{where}: split {split!r} is not a valid split name (letters, digits and '_', "
                         f"optionally joined by '.')")
    if split.lower() == "all":
        raise InputError(f"{where}: split {split!r} is reserved (Hugging Face datasets and omnibench eval "
                         f"use 'all' for every split); label the groups e.g. {UNSPLIT!r}")


@dataclass(frozen=True)
class SceneRef:
    """A scene to load, as resolved from a spec (no geometry loaded yet).

    dataset: the scene source's registered name (``demo`` | ``mesh`` | ``hm3d`` | ``s2d3ds`` | a plugin's).
    scene_id: stable, path-safe id, unique within one parsed spec (group ids are
        ``<scene_id>/<index>``); e.g. ``demo_0003``, ``00800-TEEsavR23oF``, ``s2d3ds_area_1``.
    split: the split its groups carry (docs/design.md §7): ``train`` / ``test`` for demo (by index),
        :data:`UNSPLIT` for mesh, ``train`` / ``val`` / ``test`` / ``minival`` for HM3D, ``test`` for
        2D-3D-S; always a name :func:`check_split_name` accepts.
    source: what is loaded: ``demo:<index>`` or the absolute path of the mesh file.
    up: the source's up axis (``z`` or ``y``) for OBJ/PLY files given with ``mesh:``; glTF/GLB
        (and so HM3D) are Y-up by the glTF specification and always converted to Z-up.
    meta: JSON-able extra facts for manifests (e.g. ``{"index": 3}``, the HM3D split folder read
        and why, the 2D-3D-S paper area).
    """

    dataset: str
    scene_id: str
    split: str
    source: str
    up: str = "z"
    meta: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False)

    def load(self, missing_textures: str = "error") -> Scene:
        """Load the scene (world frame: metres, +Z up) with the source that made this ref.

        missing_textures: ``"error"`` or ``"grey"`` (OBJ files: a missing MTL / texture renders
        the material's Kd); only sources whose ``load`` takes that keyword accept ``"grey"``."""
        return load_with_options(scene_source(self.dataset), self, missing_textures)

    def to_dict(self) -> dict:
        """JSON-able description (for manifests and ``scenes list --json``)."""
        d = asdict(self)
        d["meta"] = dict(self.meta)
        return d


@dataclass(frozen=True)
class SpecContext:
    """What a source's ``resolve`` knows besides its ARGS.

    item: the whole spec item (``hm3d:/data/hm3d:val``), for error messages.
    up: the ``--up`` axis given for OBJ/PLY sources (``z`` or ``y``).
    strict: raise when a source's scene list names scenes missing on disk (HM3D).
    base: folder that relative paths are resolved against (the working directory, or an ``@FILE``'s folder).
    """

    item: str
    up: str = "z"
    strict: bool = False
    base: Path = field(default_factory=Path.cwd)

    def path(self, p: str) -> Path:
        """``p`` with ``~`` expanded, relative to :attr:`base` unless absolute."""
        if not p:
            raise InputError(f"scene spec item {self.item!r}: missing path")
        path = Path(os.path.expanduser(p))
        return path if path.is_absolute() else (self.base / path)


def load_with_options(source, ref: SceneRef, missing_textures: str = "error") -> Scene:
    """``source.load(ref)``, passing ``missing_textures`` only when it is not the default (a
    source that cannot honour it is an InputError naming the option)."""
    if missing_textures == "error":
        return source.load(ref)
    import inspect

    if "missing_textures" not in inspect.signature(source.load).parameters:
        raise InputError(f"scene {ref.scene_id!r}: the {ref.dataset!r} scene source does not support "
                         f"--missing-textures {missing_textures}")
    return source.load(ref, missing_textures=missing_textures)


class SceneSource(Protocol):
    """What a registered scene source provides (``continues`` is optional)."""

    def resolve(self, args: str, ctx: SpecContext) -> list[SceneRef]:
        ...

    def load(self, ref: SceneRef) -> Scene:
        ...


SCENE_SOURCES: Registry = Registry(
    "scene source", "omnibench.scene_sources",
    ("omnibench.scenes.demo_source", "omnibench.scenes.mesh_source", "omnibench.scenes.hm3d",
     "omnibench.scenes.s2d3ds"),
    defaults={"syntax": ""})

_instances: dict[str, SceneSource] = {}


def register_scene_source(name: str, *, syntax: str = "", help: str = "") -> Callable:
    """Decorator registering a scene-source builder (``builder() -> SceneSource``; a class works).

    syntax: how a spec item of this source is written (``hm3d:ROOT[:SPLIT]``), shown in errors and help.
    """
    return SCENE_SOURCES.register(name, help=help, syntax=syntax or f"{name}:ARGS")


def scene_source(name: str) -> SceneSource:
    """The source registered as ``name`` (built once per process); unknown names list the known ones."""
    entry = SCENE_SOURCES.get(name)
    src = _instances.get(name)
    if src is None or getattr(src, "_omnibench_builder", None) is not entry.builder:
        src = entry.builder()
        for attr in ("resolve", "load"):
            if not callable(getattr(src, attr, None)):
                raise InputError(f"scene source {name!r} ({entry.origin}) has no {attr}() method")
        try:
            src._omnibench_builder = entry.builder
        except AttributeError:
            pass
        _instances[name] = src
    return src


def available_scene_sources() -> dict[str, Entry]:
    """Every registered scene source by name (built-ins and entry points)."""
    return SCENE_SOURCES.entries()


def source_syntax() -> str:
    """The registered sources' item syntaxes, for messages: ``demo[:SPLIT|N|A-B], mesh:PATH, ...``."""
    return ", ".join(e.syntax for e in available_scene_sources().values())
