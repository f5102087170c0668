"""Scene sources: the registry behind ``NAME:ARGS`` scene-spec items (docs/design.md §9).

A scene source turns the ``ARGS`` of a spec item into :class:`SceneRef` records (cheap: it may
list folders and check files, never load a mesh) and loads one ref into a :class:`Scene`::

    @register_scene_source("mydata", syntax="mydata:ROOT", help="my scans")
    class MyData(SceneSource):
        def resolve(self, args: str, ctx: SpecContext) -> list[SceneRef]: ...
        def load(self, ref: SceneRef) -> Scene: ...

The registered builder takes no argument and returns the source (a class is such a builder).
Everything else omnibench asks a source has a default on :class:`SceneSource` (which files a ref
is read from, its header facts for the dry run, the licence note of the dataset card, notes for
``scenes list``, which of the paper's evaluation sets its data is, whether a comma item continues
its ARGS); a source that does not derive from it gets those defaults for whatever it does not
define. Built-in sources: ``demo`` (``omnibench.scenes.demo_source``), ``mesh``
(``omnibench.scenes.mesh_source``), ``hm3d``, ``s2d3ds``; installed packages add theirs through the
``omnibench.scene_sources`` entry-point group. Only these modules know a dataset by name: every
other module asks the source.
"""

from __future__ import annotations

import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from omnibench.errors import InputError
from omnibench.registry import Entry, Registry
from omnibench.scenes.base import HeaderFacts, Scene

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


class SceneSource:
    """A scene source: ``resolve`` and ``load`` are its own; every other hook has a default that
    suits a source whose refs name one mesh file (``ref.source`` its path) or none (a procedural
    source). Built-in sources derive from it; a registered object that does not gets the defaults
    for the hooks it does not define (:func:`scene_source`)."""

    #: The dataset card's note on what may be done with renders of this source's scenes (renders
    #: are derived works of the scenes they show, so the scenes' own terms apply).
    licence: str = "the licence of the source scenes applies."
    #: The card's Hugging Face ``license:`` id for renders of this source's scenes alone (a dataset
    #: of several sources whose ids differ is ``other``).
    licence_id: str = "other"
    #: the source's scenes are test data only (a zero-shot test set): training presets refuse them
    test_only: bool = False

    def resolve(self, args: str, ctx: SpecContext) -> list[SceneRef]:
        """The refs of one spec item's ARGS (cheap: list folders, check files, load no mesh). Every
        registered source defines its own (:func:`scene_source` refuses one that does not); the base
        answers only for data whose source is not installed (:func:`recorded_source`)."""
        raise InputError(f"scene spec item {ctx.item!r}: no installed scene source reads it")

    def load(self, ref: SceneRef) -> Scene:
        """One ref as a Scene in the world frame (metres, +Z up); see :meth:`resolve` for the base's."""
        raise InputError(f"scene {ref.scene_id!r} ({ref.dataset}): its scene source is not installed here, so it "
                         f"cannot be loaded")

    def continues(self, token: str) -> bool:
        """True when a bare comma item continues the preceding item's ARGS (default: never)."""
        return False

    def input_files(self, ref: SceneRef) -> list[Path]:
        """The files ``ref`` is loaded from (mesh, MTL, textures, glTF buffers and images; absolute,
        stable order), fingerprinted so that a resumed render notices a changed input. Default:
        those of the mesh file ``ref.source`` names, [] when it names no file."""
        from omnibench.scenes.inputs import mesh_input_files

        return mesh_input_files(Path(ref.source)) if ref.source else []

    def header_facts(self, ref: SceneRef) -> HeaderFacts:
        """Triangles, texture sizes and file bytes of ``ref`` for ``render --dry-run``, without
        building it; an InputError for what loading would fail on. Default: the headers of the
        mesh file ``ref.source`` names, else the procedural estimate (``estimated=True``)."""
        from omnibench.scenes.headers import mesh_file_header, procedural_header

        path = Path(ref.source)
        return mesh_file_header(path, ref.scene_id) if ref.source and path.is_file() else procedural_header()

    def list_notes(self, refs: list[SceneRef]) -> list[str]:
        """Lines ``scenes list`` prints (stderr) about these refs of this source, e.g. how what is on
        disk compares with the source's scene lists (default: none)."""
        return []

    def paper_data(self, splits: set[str], rig: str) -> str:
        """Which of the paper's evaluation sets (``omnibench.eval.paper_data.PAPER_DATA``) a dataset
        of only this source's scenes is, from its groups' splits and its rig (the manifest's
        ``config.rig``); "" for none (default)."""
        return ""


class MeshFileSource(SceneSource):
    """A source whose every ref is one mesh file (``ref.source`` its absolute path): a missing file
    is an error of the dry run, not a procedural scene."""

    def header_facts(self, ref: SceneRef) -> HeaderFacts:
        from omnibench.scenes.headers import mesh_file_header

        return mesh_file_header(Path(ref.source), ref.scene_id)


#: the hooks a registered object that does not derive from SceneSource may define itself
_HOOKS = ("resolve", "load", "continues", "input_files", "header_facts", "list_notes", "paper_data",
          "licence", "licence_id")


class _WithDefaults(SceneSource):
    """A registered source that does not derive from SceneSource: its own hooks, the defaults for
    the rest (its ``load`` is its own bound method, so ``load_with_options`` sees its signature)."""

    def __init__(self, source: object):
        self.source = source
        for name in _HOOKS:
            if hasattr(source, name):
                setattr(self, name, getattr(source, name))


SCENE_SOURCES: Registry = Registry(
    "scene source", "omnibench.scene_sources",
    ("omnibench.scenes.demo_source", "omnibench.scenes.mesh_source", "omnibench.scenes.hm3d",
     "omnibench.scenes.s2d3ds"),
    defaults={"syntax": ""})


@dataclass(frozen=True)
class _Built:
    source: SceneSource
    builder: Callable


_instances: dict[str, _Built] = {}


def register_scene_source(name: str, *, syntax: str = "", help: str = "") -> Callable:
    """Decorator registering a scene-source builder (``builder() -> SceneSource``; a class works).

    syntax: how a spec item of this source is written (``hm3d:ROOT[:SPLIT]``), shown in errors and help.
    """
    return SCENE_SOURCES.register(name, help=help, syntax=syntax or f"{name}:ARGS")


def scene_source(name: str) -> SceneSource:
    """The source registered as ``name`` (built once per process), with the SceneSource defaults for
    the hooks it does not define; unknown names list the known ones."""
    entry = SCENE_SOURCES.get(name)
    src = _instances.get(name)
    if src is None or src.builder is not entry.builder:
        built = entry.builder()
        for attr in ("resolve", "load"):
            own = getattr(built, attr, None)
            if not callable(own) or getattr(type(built), attr, None) is getattr(SceneSource, attr):
                raise InputError(f"scene source {name!r} ({entry.origin}) has no {attr}() method")
        src = _Built(built if isinstance(built, SceneSource) else _WithDefaults(built), entry.builder)
        _instances[name] = src
    return src.source


def recorded_source(name: str) -> SceneSource:
    """The source a manifest's ``dataset`` name stands for: the one registered under ``name``, else
    (data written with a plugin that is not installed here) the SceneSource defaults."""
    return scene_source(name) if name in available_scene_sources() else SceneSource()


def available_scene_sources() -> dict[str, Entry]:
    """Every registered scene source by name (built-ins and entry points)."""
    return SCENE_SOURCES.entries()


def source_syntax() -> str:
    """The registered sources' item syntaxes, for messages: ``demo[:SPLIT|N|A-B], mesh:PATH, ...``."""
    return ", ".join(e.syntax for e in available_scene_sources().values())
