"""HM3D v0.2 (Habitat-Matterport 3D) scenes from the raw textured GLB packages.

Layout (the ``hm3d-<split>-glb-v0.2`` tar files, extracted under one ROOT)::

    ROOT/<split>/<NNNNN-id>/<id>.glb          e.g. ROOT/val/00800-TEEsavR23oF/TEEsavR23oF.glb

``ROOT/hm3d-<split>-glb-v0.2/`` is accepted for ``ROOT/<split>/``, and ROOT may itself be a split
folder. Frame: the GLBs are glTF, Y-up, metres; they are turned Z-up by (x, y, z) -> (x, -z, y).

Splits: HM3D v0.2 has 800 train and 100 val scenes; its test GLBs are withheld. The paper used
800 train / 200 test; here **val serves as the test split**: ``hm3d:ROOT:test`` reads ``val/``
(unless a ``test/`` folder exists) and labels the groups ``test``; the SceneRef meta says so.

The habitat packages (``hm3d-<split>-habitat-v0.2``) hold ``<id>.basis.glb`` with Basis Universal
textures that cannot be decoded here: such a scene fails to load with a clear InputError, and a
split folder that has only those fails at parse time, naming the package to download instead.

Scene lists: ``scenes/hm3d/<split>.txt`` (one ``NNNNN-id`` per line) order what is found and
catch scenes filed under the wrong split (a train scene in val would leak into the test set).
``check_split`` reports listed scenes that are missing under ROOT.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from omnibench.errors import InputError
from omnibench.scenes.base import Scene
from omnibench.scenes.sources import MeshFileSource, SceneRef, SpecContext, register_scene_source

SPLITS = ("train", "val", "test", "minival", "all")
_SCENE_DIR_LOOSE = re.compile(r"^\d{5}-[A-Za-z0-9_]+$")
VAL_AS_TEST_NOTE = ("HM3D v0.2 test GLBs are withheld; the 100 val scenes serve as the test split "
                    "(the paper's 200 test scenes are not public)")


def lists_dir() -> Path:
    """Folder of the HM3D scene lists: $OMNIBENCH_SCENE_LISTS/hm3d, else the lists shipped with the
    package (the source tree's scenes/hm3d is their user-facing copy)."""
    from omnibench.resources import asset_path

    env = os.environ.get("OMNIBENCH_SCENE_LISTS")
    if env:
        return Path(env) / "hm3d"
    return asset_path("scenes", "hm3d")


def read_list(split: str) -> list[str] | None:
    """Scene folder names listed for ``split`` (``train`` / ``val`` / ``minival``), or None.
    A list in $OMNIBENCH_SCENE_LISTS/hm3d wins over the shipped one of the same split."""
    from omnibench.resources import asset_path

    for d in dict.fromkeys((lists_dir(), asset_path("scenes", "hm3d"))):
        f = d / f"{split}.txt"
        if f.is_file():
            break
    else:
        return None
    names = []
    for line in f.read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            names.append(line)
    return names


def _split_dir(root: Path, split: str) -> Path | None:
    for cand in (root / split, root / f"hm3d-{split}-glb-v0.2"):
        if cand.is_dir():
            return cand
    return None


def _scene_dirs(folder: Path) -> list[Path]:
    return sorted(d for d in folder.iterdir() if d.is_dir() and _SCENE_DIR_LOOSE.match(d.name))


@dataclass
class SplitCheck:
    """What ROOT holds for one split compared with its list (names are ``NNNNN-id``)."""

    split: str
    folder: str | None
    found: list[str]
    missing: list[str]      # listed, not under ROOT
    unlisted: list[str]     # under ROOT, not in the list
    listed: int | None      # length of the list, None without a list

    def summary(self) -> str:
        if self.listed is None:
            return f"hm3d {self.split}: {len(self.found)} scenes in {self.folder} (no scene list to check against)"
        s = f"hm3d {self.split}: {len(self.found)} scenes in {self.folder}; {len(self.missing)} of {self.listed} listed missing"
        if self.missing:
            s += " (" + ", ".join(self.missing[:5]) + (", ..." if len(self.missing) > 5 else "") + ")"
        if self.unlisted:
            s += f"; {len(self.unlisted)} not in the list"
        return s


def check_split(root: str | Path, split: str) -> SplitCheck:
    """Compare the scene folders under ROOT for ``split`` with ``scenes/hm3d/<split>.txt``."""
    root = Path(root)
    read_split = "val" if split == "test" and _split_dir(root, "test") is None else split
    folder = _split_dir(root, read_split)
    found = [d.name for d in _scene_dirs(folder)] if folder else []
    lst = read_list(read_split)
    if lst is None:
        return SplitCheck(split, str(folder) if folder else None, found, [], [], None)
    fs, ls = set(found), set(lst)
    return SplitCheck(split, str(folder) if folder else None, found,
                      [n for n in lst if n not in fs], sorted(fs - ls), len(lst))


def resolve(root: Path, split: str | None, *, strict: bool = False, item: str = "") -> list[SceneRef]:
    """SceneRefs for ``hm3d:ROOT[:split]`` (cheap: lists folders, loads nothing)."""
    where = f"scene spec item {item!r}" if item else f"hm3d root {root}"
    if not root.is_dir():
        raise InputError(f"{where}: HM3D root folder {root} not found")
    # ROOT may itself be a split folder (holds NNNNN-id folders directly)
    direct = _scene_dirs(root)
    if direct and _split_dir(root, "train") is None and _split_dir(root, "val") is None:
        name = root.name.lower()
        inferred = next((s for s in ("train", "val", "minival", "test") if name in (s, f"hm3d-{s}-glb-v0.2")), None)
        label = split or inferred
        if label is None or label == "all":
            raise InputError(f"{where}: {root} holds scene folders directly; say which split they are, "
                             f"e.g. 'hm3d:{root}:val'")
        return _refs_for(root, root, label, label, strict, where)
    splits = ["train", "val"] if split in (None, "all") else [split]
    refs = []
    for s in splits:
        read = s
        if s == "test" and _split_dir(root, "test") is None:
            read = "val"
        folder = _split_dir(root, read)
        if folder is None:
            if split in (None, "all") and s == "train" and _split_dir(root, "val") is not None:
                continue  # a val-only download is fine for 'hm3d:ROOT'
            if split in (None, "all") and s == "val" and refs:
                continue
            raise InputError(f"{where}: no {read}/ (or hm3d-{read}-glb-v0.2/) folder under {root}; "
                             f"expected ROOT/{read}/<NNNNN-id>/<id>.glb")
        refs.extend(_refs_for(root, folder, s, read, strict, where))
    return refs


def _refs_for(root: Path, folder: Path, label: str, read: str, strict: bool, where: str) -> list:
    dirs = {d.name: d for d in _scene_dirs(folder)}
    if not dirs:
        raise InputError(f"{where}: {folder} holds no HM3D scene folders (NNNNN-id)")
    lst = read_list(read)
    # a scene filed under the wrong split would leak between train and test
    for other in ("train", "val"):
        if other == read or read == "minival":
            continue
        other_list = read_list(other)
        if other_list:
            leaked = sorted(set(dirs) & set(other_list))
            if leaked:
                raise InputError(f"{where}: {folder} holds {len(leaked)} scene(s) of the HM3D {other} split "
                                 f"({', '.join(leaked[:5])}); keep the splits apart")
    if lst is not None:
        missing = [n for n in lst if n not in dirs]
        if strict and missing:
            raise InputError(f"{where}: {len(missing)} of {len(lst)} listed {read} scenes are missing under "
                             f"{folder} ({', '.join(missing[:5])}{', ...' if len(missing) > 5 else ''})")
        names = [n for n in lst if n in dirs] + sorted(n for n in dirs if n not in set(lst))
    else:
        names = sorted(dirs)
    refs = []
    n_basis_only = 0
    for name in names:
        d = dirs[name]
        sid = name.split("-", 1)[1]
        glb = d / f"{sid}.glb"
        basis = d / f"{sid}.basis.glb"
        if not glb.is_file():
            plain = [f for f in d.glob("*.glb") if not f.name.endswith((".basis.glb", ".semantic.glb"))]
            if len(plain) == 1:
                glb = plain[0]
            elif basis.is_file():
                glb = basis
                n_basis_only += 1
        meta = {"split_dir": read, "listed": lst is not None and name in lst}
        if label == "test" and read == "val":
            meta["note"] = VAL_AS_TEST_NOTE
        refs.append(SceneRef("hm3d", name, label, str(glb.absolute()), "y", meta))
    if n_basis_only == len(refs):
        raise InputError(f"{where}: {folder} holds only habitat *.basis.glb files (Basis Universal "
                         f"textures omnibench cannot decode); download and extract the raw textured "
                         f"hm3d-{read}-glb-v0.2 package instead (see scenes/README.md)")
    return refs


def load_hm3d_scene(ref) -> Scene:
    """Load one HM3D scene GLB into the Z-up world (metres)."""
    from omnibench.scenes.mesh_loader import load_mesh_file

    path = Path(ref.source)
    if path.name.endswith(".basis.glb"):
        from omnibench.scenes.gltf import basis_error
        raise basis_error(path)
    if not path.is_file():
        raise InputError(f"HM3D scene {ref.scene_id}: {path} not found (expected "
                         f"<split>/{ref.scene_id}/{ref.scene_id.split('-', 1)[-1]}.glb)")
    meshes = load_mesh_file(path, up="y")
    meta = {"up": "y", **dict(ref.meta)}
    return Scene(scene_id=ref.scene_id, dataset="hm3d", split=ref.split, meshes=meshes, indoor=True,
                 source=str(path), meta=meta)


@register_scene_source("hm3d", syntax="hm3d:ROOT[:SPLIT]",
                       help="HM3D v0.2 raw textured GLBs (ROOT/<split>/<NNNNN-id>/<id>.glb); val serves as test")
class HM3DSource(MeshFileSource):
    """``hm3d:ROOT[:SPLIT]``, SPLIT in train | val | test | minival | all (default train + val)."""

    licence = ("renders of Habitat-Matterport 3D (HM3D) scenes: derived from HM3D, so the HM3D terms of use under "
               "which you downloaded the scenes (Matterport's academic, non-commercial licence) apply to them; "
               "do not redistribute them beyond what those terms allow.")

    def resolve(self, args: str, ctx: SpecContext) -> list[SceneRef]:
        if not args:
            raise InputError(f"scene spec item {ctx.item!r}: missing ROOT (e.g. 'hm3d:/data/hm3d:val')")
        root, split = args, None
        head, sep, tail = args.rpartition(":")
        if sep and tail.lower() in SPLITS:
            root, split = head, tail.lower()
        return resolve(ctx.path(root), split, strict=ctx.strict, item=ctx.item)

    def load(self, ref: SceneRef) -> Scene:
        return load_hm3d_scene(ref)

    def list_notes(self, refs: list[SceneRef]) -> list[str]:
        """For each ROOT and split: how the scene folders under ROOT compare with the scene list, and
        the note that val serves as test where it does."""
        lines, seen = [], set()
        for r in refs:
            root = Path(r.source).parents[2]
            key = (str(root), r.split)
            if key in seen:
                continue
            seen.add(key)
            lines.append(check_split(root, r.split).summary())
            if r.split == "test" and r.meta.get("note"):
                lines.append(f"note: {r.meta['note']}")
        return lines

    def paper_data(self, splits: set[str], rig: str) -> str:
        """``hm3d-test`` (the paper's Tables I-II) when every group is of the test split."""
        return "hm3d-test" if splits == {"test"} else ""
