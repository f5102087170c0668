"""``load_rig``: a preset name (``rigs/<name>.yaml``), a rig YAML path, or a Kalibr camchain path.

Rig YAML (angles in degrees, lengths in metres, rig frame Z-up)::

    type: random            # random | ring | fixed | kalibr
    name: random            # optional, defaults to the file name
    num_cameras: 4          # random / ring
    fov_deg: [160, 360]     # random: [min, max]; ring: one value
    radius: 0.1             # random: camera centres in a ball of this radius; ring: circle radius
    rotation: uniform       # random: uniform | level (with max_tilt_deg)
    cameras:                # fixed: list of {fov_deg, T_rig_cam | position + yaw/pitch/roll_deg, camera}
    camchain: cams.yaml     # kalibr: path relative to this file; optional fov_deg, T_rig_cam0
    placement:              # any type: PlacementConfig fields (omnibench.rigs.placement_options);
      indoor: auto          #   a preset's and --placement KEY=VALUE override them key by key
      height_range: [1.2, 1.8]

A file whose top level has ``cam0`` with ``camera_model`` is read as a Kalibr camchain directly.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

from omnibench.errors import InputError
from omnibench.resources import asset_path
from omnibench.rigs.samplers import (FixedRigSampler, RandomRigSampler, RingRigSampler, camera_from_yaml,
                                     kalibr_rig)
from omnibench.rigs.spec import RigSampler

#: Where the shipped presets live (package data; the source tree's ``rigs/`` is the user-facing copy).
PRESET_DIR = asset_path("rigs")


def preset_dirs() -> list[Path]:
    """``$OMNIBENCH_RIGS_DIR`` (when set, searched first), then the shipped presets."""
    env = os.environ.get("OMNIBENCH_RIGS_DIR")
    return ([Path(env)] if env else []) + [PRESET_DIR]


def list_presets() -> list[str]:
    """Names of the rig presets (``rigs/*.yaml``)."""
    names = set()
    for d in preset_dirs():
        if d.is_dir():
            names.update(p.stem for p in d.glob("*.yaml"))
    return sorted(names)


def _read_yaml(path: Path) -> dict:
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise InputError(f"rig file {path}: not valid YAML ({e})") from None
    except RecursionError:  # the YAML composer recurses once per nesting level
        raise InputError(f"rig file {path}: not valid YAML (nested too deeply)") from None
    except OSError as e:
        raise InputError(f"rig file {path}: cannot be read ({e})") from None
    if not isinstance(data, dict):
        raise InputError(f"rig file {path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def _is_camchain(data: dict) -> bool:
    return isinstance(data.get("cam0"), dict) and "camera_model" in data["cam0"]


_ALLOWED = {
    "random": {"num_cameras", "fov_deg", "radius", "rotation", "max_tilt_deg"},
    "ring": {"num_cameras", "fov_deg", "radius", "pitch_deg"},
    "fixed": {"cameras"},
    "kalibr": {"camchain", "fov_deg", "T_rig_cam0"},
}


def rig_from_dict(data: dict, name: str, base_dir: Path, where: str) -> RigSampler:
    """Build a sampler from a parsed rig YAML mapping (see the module docstring)."""
    kind = data.get("type")
    if kind not in _ALLOWED:
        raise InputError(f"{where}: 'type' must be one of {sorted(_ALLOWED)}, got {kind!r}")
    name = str(data.get("name", name))
    extra = set(data) - _ALLOWED[kind] - {"type", "name", "description", "placement"}
    if extra:
        raise InputError(f"{where}: unknown keys {sorted(extra)} for type {kind!r} "
                         f"(allowed: {sorted(_ALLOWED[kind])})")
    opts = {k: data[k] for k in _ALLOWED[kind] if k in data}
    try:
        if kind == "random":
            return RandomRigSampler(name=name, **opts)
        if kind == "ring":
            return RingRigSampler(name=name, **opts)
    except (TypeError, InputError) as e:
        raise InputError(f"{where}: {e}") from None
    if kind == "fixed":
        cams = opts.get("cameras")
        if not isinstance(cams, list) or not cams:
            raise InputError(f"{where}: type fixed needs a non-empty 'cameras' list")
        return FixedRigSampler([camera_from_yaml(c, f"{where} camera {i}") for i, c in enumerate(cams)], name=name)
    chain_path = _camchain_path(data, base_dir)
    if chain_path is None:
        raise InputError(f"{where}: type kalibr needs 'camchain: PATH'")
    T0 = opts.get("T_rig_cam0")
    if T0 is not None:
        from omnibench.geometry.kalibr import rigid_matrix

        T0 = rigid_matrix(where, "T_rig_cam0", T0)
    return kalibr_rig(str(chain_path), fov_deg=opts.get("fov_deg"), T_rig_cam0=T0, name=name)


class RigRead(NamedTuple):
    """What :func:`read_rig` read: the sampler, the typed ``placement:`` mapping of the YAML
    (``PlacementConfig`` fields, see ``omnibench.rigs.placement_options``; {} for a rig without one
    or a Kalibr camchain) and the files the rig was read from (the YAML or camchain, and the
    camchain a ``type: kalibr`` YAML names), for a render's manifest to fingerprint."""

    sampler: RigSampler
    placement: dict
    files: tuple[Path, ...]


def load_rig(name_or_path: str) -> RigSampler:
    """Rig sampler from a preset name (``rigs/<name>.yaml``), a rig YAML path or a Kalibr camchain path."""
    return read_rig(name_or_path).sampler


def _camchain_path(data: dict, base_dir: Path) -> Path | None:
    chain = data.get("camchain") if data.get("type") == "kalibr" else None
    if not isinstance(chain, str) or not chain:
        return None
    return Path(chain) if os.path.isabs(chain) else base_dir / chain


def read_rig(name_or_path: str) -> RigRead:
    """The rig of ``name_or_path`` (see :func:`load_rig`) with its placement mapping and the files
    it came from, from one read of the file."""
    from omnibench.rigs.placement_options import parse_placement

    if not name_or_path:
        raise InputError("no rig given; use a preset name (" + ", ".join(list_presets()) + ") or a YAML path")
    path = Path(name_or_path).expanduser()
    # a bare name is a preset first: a file of that name in the working folder must not shadow it
    bare = os.sep not in name_or_path and not name_or_path.endswith((".yaml", ".yml"))
    if bare or not path.is_file():
        for d in preset_dirs():
            cand = d / f"{name_or_path}.yaml"
            if cand.is_file():
                path = cand
                break
        else:
            if not path.is_file():
                if not bare:
                    raise InputError(f"rig file {name_or_path} does not exist")
                raise InputError(f"unknown rig {name_or_path!r}: not a file and not a preset "
                                 f"(presets: {', '.join(list_presets()) or 'none found in ' + str(PRESET_DIR)})")
    data = _read_yaml(path)
    if _is_camchain(data):
        return RigRead(kalibr_rig(str(path)), {}, (path.absolute(),))
    placement = parse_placement(data.get("placement") or {}, f"rig file {path}: placement")
    sampler = rig_from_dict(data, path.stem, path.parent, f"rig file {path}")
    chain = _camchain_path(data, path.parent)
    return RigRead(sampler, placement, (path.absolute(),) + ((chain.absolute(),) if chain is not None else ()))
