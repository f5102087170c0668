"""The dataset card ``README.md`` of a dataset folder: a Hugging Face card whose YAML header maps
each split to its shard files (so ``datasets.load_dataset(DIR)`` shows the groups' splits: ``train``
/ ``test``, ``unsplit`` for ``mesh:``) and whose body holds a snippet that loads the folder as
written, the conventions, the command and versions that made the data, the counts and the licence
note of the source scenes. Rewritten from the manifest at the end of every render.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

from omnibench.data.manifest import SHARDS_DIR
from omnibench.data.writer import atomic_write_bytes

CARD_NAME = "README.md"
#: The line that marks a card as omnibench's: only such a README.md is ever replaced.
CARD_MARKER = "<!-- omnibench dataset card: written by 'omnibench render' from manifest.json; a re-render replaces it -->"

#: The card's ``license:`` when no scene is recorded: omnibench's own.
_OWN_LICENCE_ID = "mit"

#: Render options recorded in the manifest config, in the order the reconstructed command gives them.
_COMMAND_OPTIONS = (("scenes", "--scenes"), ("rig", "--rig"), ("groups_per_scene", "--groups-per-scene"),
                    ("height", "--height"), ("seed", "--seed"), ("renderer", "--renderer"),
                    ("depth_dtype", "--depth-dtype"), ("groups_per_shard", "--groups-per-shard"),
                    ("max_range", "--max-range"), ("max_scenes", "--max-scenes"), ("up", "--up"))


def render_command(config: dict, out: str) -> str:
    """An ``omnibench render`` command line that reproduces ``config`` (a manifest's ``config``)."""
    parts = ["omnibench", "render"]
    for key, flag in _COMMAND_OPTIONS:
        value = config.get(key)
        if value is not None:
            parts += [flag, str(value)]
    if config.get("normals"):
        parts.append("--normals")
    native = config.get("native")
    if isinstance(native, dict):
        parts += ["--native", "--native-size", str(native.get("size")), "--native-scale", f"{native.get('scale'):g}"]
    parts += ["--out", out]
    return shlex.join(parts)


def _yaml_str(s: str) -> str:
    return json.dumps(s)  # a JSON string is a valid YAML scalar, quoting whatever a path holds


def loading_snippet(root: Path, splits: list[str], config: dict) -> list[str]:
    """The card's Python snippet, runnable as written: it loads ``root`` (its absolute path) with
    ``datasets.load_dataset`` and decodes view 0 of the first group of ``splits[0]`` (and its native
    view, camera and depth when ``config`` records ``native``)."""
    h, w = config.get("height"), config.get("width")
    depth_dtype = "float16" if config.get("depth_dtype", "half") == "half" else "float32"
    native = bool(config.get("native"))
    code = [
        ("import io, json, datasets, OpenEXR" if native else "import io, datasets, OpenEXR", ""),
        (f"ds = datasets.load_dataset({json.dumps(str(root), ensure_ascii=False)})", f"splits: {', '.join(splits)}"),
        (f"row = ds[{json.dumps(splits[0])}][0]", "one group of S views"),
        ("rgb0 = row[\"rgb\"][0]", f"PIL image, {w}x{h}, RGB"),
        ("depth0 = OpenEXR.File(io.BytesIO(row[\"depth\"][0])).channels()[\"Z\"].pixels",
         f"numpy {depth_dtype} [{h}, {w}]: range in metres, 0 = invalid"),
    ]
    if native:
        code += [("cam0 = json.loads(row[\"native_camera\"][0])", "Kalibr camchain keys; resolution [W, H]"),
                 ("native0 = row[\"native_rgb\"][0]", "PIL image, view 0's camera at its own resolution"),
                 ("ndepth0 = OpenEXR.File(io.BytesIO(row[\"native_depth\"][0])).channels()[\"Z\"].pixels",
                  f"numpy {depth_dtype} [H, W] of cam0: range along each pixel's ray, 0 = invalid")]
    col = max(len(c) for c, _ in code) + 2
    return (["```python", "# pip install datasets Pillow OpenEXR    (or: pip install 'omnibench[hf]')"]
            + [f"{c:<{col}}# {note}" if note else c for c, note in code] + ["```"])


_NATIVE_TOO = ", and each camera's native view in its own model"
#: The card's paragraph on the native columns (``render --native``).
_NATIVE_TEXT = (
    "Native views (`render --native`): per view, `native_rgb[k]` is the camera's own image (decoded as a PIL "
    "image like `rgb`), `native_depth[k]` its range map (single-channel OpenEXR like `depth`, range in metres "
    "along each pixel's ray, 0 = invalid: outside the model's image, outside the FOV cone or no hit) and "
    "`native_camera[k]` a JSON string of Kalibr camchain keys (`camera_model`, `intrinsics`, "
    "`distortion_model`, `distortion_coeffs`, `resolution` [W, H]; pixel centres at integers, OpenCV "
    "convention) that `omnibench.geometry.kalibr.camera_from_camchain` reads; both images have that "
    "resolution. A calibrated camera is rendered in its own model (resolution x `--native-scale`), a "
    "FOV-only camera as an equidistant fisheye of its FOV, `--native-size` pixels square. `native_normals` "
    "cells (with `--normals`) are like `normals`.")


def _licences(datasets: list[str]) -> tuple[str, list[str]]:
    """The card's Hugging Face ``license:`` id (the one every source of ``datasets`` shares, else
    ``other``) and its "Licence of the source scenes" lines, as each scene source words them."""
    from omnibench.scenes.sources import recorded_source

    sources = {d: recorded_source(d) for d in datasets}
    ids = {src.licence_id for src in sources.values()} or {_OWN_LICENCE_ID}
    return (ids.pop() if len(ids) == 1 else "other"), [f"- `{d}`: {src.licence}" for d, src in sources.items()]


def _yaml_header(by_split: dict[str, list[str]], licence_id: str) -> list[str]:
    """The card's YAML header: each split's shard files (``datasets.load_dataset(DIR)`` reads them), the
    licence id, the task and tags."""
    head = ["---"]
    if by_split:
        head += ["configs:", "- config_name: default", "  data_files:"]
    for split, files in by_split.items():
        head += [f"  - split: {_yaml_str(split)}", "    path:"] + [f"    - {_yaml_str(f)}" for f in files]
    return head + [f"license: {licence_id}", "task_categories:", "- depth-estimation", "tags:", "- omnidirectional",
                   "- equirectangular", "- fisheye", "- rgb-d", "- omnibench", "---", ""]


def card_text(manifest: dict, root: str | Path) -> str:
    """The dataset card of the dataset described by ``manifest`` in folder ``root`` (its snippet
    names ``root``'s absolute path)."""
    root = Path(root).resolve()
    by_split: dict[str, list[str]] = {}
    for name, rec in sorted(manifest.get("shards", {}).items()):
        by_split.setdefault(rec["split"], []).append(f"{SHARDS_DIR}/{name}")
    config = manifest.get("config", {})
    counts = manifest.get("counts", {})
    licence_id, licence_lines = _licences(sorted({s["dataset"] for s in manifest.get("scenes", [])}))
    head = _yaml_header(by_split, licence_id)
    versions = manifest.get("versions", {})
    h, w = config.get("height"), config.get("width")
    half = config.get("depth_dtype", "half") == "half"
    if by_split:
        loading = loading_snippet(root, list(by_split), config) + [
            "",
            "The path is where this folder was rendered; after moving or uploading it, pass the new path or "
            "the Hub repository id. `datasets` decodes each `rgb` cell as a PIL image (it needs Pillow for "
            "that) and yields each `depth` cell as the bytes of a single-channel OpenEXR file (channel `Z`); "
            "OpenEXR decodes one to a numpy "
            + ("`float16` array (stored as half: `--depth-dtype half`); `.astype(\"float32\")` it before "
               "arithmetic. " if half else "`float32` array (stored as float32: `--depth-dtype float32`). ")
            + "`omnibench.data.codecs.decode_exr(cell)` decodes one to float32 too; omnibench's own reader is "
            "`omnibench.data.open_dataset(DIR)`."
            + (" `normals` cells are OpenEXR half files too (channels `X`, `Y`, `Z`, camera frame)."
               if config.get("normals") else ""),
            *(["", _NATIVE_TEXT] if config.get("native") else []),
        ]
    else:
        loading = ["No shard has been written yet: there is nothing to load."]
    body = [
        CARD_MARKER,
        "",
        f"# {root.name}",
        "",
        f"An omnibench dataset: {counts.get('groups', 0)} groups of multi-camera ERP RGB-D views "
        f"({w}x{h}{_NATIVE_TOO if config.get('native') else ''}) rendered from {counts.get('scenes_done', 0)} scene(s) with the `{config.get('rig')}` rig. "
        + ("" if manifest.get("complete") else "**Incomplete**: some planned shards are missing (see manifest.json)."),
        "",
        "## Loading",
        "",
        *loading,
        "",
        "## Conventions",
        "",
        "- One row per group of S views; `rgb[k]`/`depth[k]`/`fov_deg[k]` belong to view k.",
        "- ERP images are W = 2H, pixel centres at +0.5; longitude atan2(x, z), latitude asin(-y).",
        "- Depth is **range** (distance along the ray) in metres; 0 = invalid (no hit or beyond the range cap "
        f"of {config.get('max_range')} m).",
        "- Camera frame OpenCV (+x right, +y down, +z forward); world +Z up; `T_world_cam` (16·S float64, "
        "row-major 4x4 per view) maps camera points into the world.",
        "- A camera of field of view θ sees the rays within θ/2 of its +z axis (`fov_deg`).",
        *(["- `native_rgb[k]`/`native_depth[k]`/`native_camera[k]` are view k's camera in its own model; its "
           "pose is `T_world_cam` of view k."] if config.get("native") else []),
        "",
        "## How it was made",
        "",
        "```bash",
        render_command(config, root.name),
        "```",
        "",
        f"omnibench {versions.get('omnibench', '?')}" + (f" (commit {manifest['git_commit']})"
                                                        if manifest.get("git_commit") else "")
        + "; " + ", ".join(f"{k} {v}" for k, v in sorted(versions.items()) if k != "omnibench") + ".",
        f"Config sha256 `{manifest.get('config_sha256', '')}`, content sha256 `{manifest.get('content_sha256', '')}`; "
        f"created {manifest.get('created', '?')}, updated {manifest.get('updated', '?')}.",
        "",
        "## Counts",
        "",
        "| split | groups | shards |",
        "|---|---|---|",
    ]
    for split, files in by_split.items():
        body.append(f"| {split} | {counts.get('groups_by_split', {}).get(split, 0)} | {len(files)} |")
    body += ["", f"{counts.get('scenes_done', 0)} of {counts.get('scenes_planned', 0)} scenes done, "
                 f"{counts.get('scenes_failed', 0)} failed; {counts.get('bytes', 0) / 1e6:.1f} MB of shards.",
             "", "## Licence of the source scenes", ""]
    body += licence_lines
    return "\n".join(head + body) + "\n"


def write_dataset_card(root: str | Path, manifest: dict) -> Path | None:
    """Write ``root/README.md`` from ``manifest`` atomically; returns its path. A README.md that
    omnibench did not write (no :data:`CARD_MARKER`) is kept untouched and None is returned."""
    root = Path(root)
    path = root / CARD_NAME
    if path.exists():
        try:
            ours = CARD_MARKER in path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            ours = False
        if not ours:
            return None
    atomic_write_bytes(path, card_text(manifest, root).encode())
    return path
