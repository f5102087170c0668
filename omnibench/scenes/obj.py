"""Wavefront OBJ + MTL reader, vectorized for multi-million-triangle scans (2D-3D-S, HM3D OBJs).

Frame: the file's own coordinates (metres), returned unchanged; ``mesh_loader`` applies the up
axis. One ``SceneMesh`` per material (``usemtl``), each holding only the vertices its faces use
(a vertex is a distinct (position, texcoord) pair), with the material's ``map_Kd`` texture or,
without one, its ``Kd`` colour. Texture coordinates are kept as written (OBJ's v is up, like
``SceneMesh.uv``); images are decoded with row 0 at the top. Textures used by several materials
are decoded once and shared. ``map_Kd`` options ``-o`` / ``-s`` (offset / scale of uv) are
applied; other options are skipped. A texture shows unchanged: ``Kd`` does not tint it.

Exporter quirks accepted (docs/scenes.md "Meshes as exporters write them"): faces with fewer
than three corners and triangles with a repeated corner are skipped and counted in ONE
:class:`~omnibench.scenes.base.MeshWarning` per file; ``l`` / ``p`` / ``s`` / ``o`` / ``g``
lines are ignored; ``vn`` normals become the shading normals of a material whose faces all name
one (a vertex is then a (position, texcoord, normal) triple); polygons are fan-triangulated;
negative (relative) indices; CRLF line ends, ``\\`` line continuations, tabs as separators,
comments (also after a statement) and blank lines anywhere; material names with spaces; several
``mtllib`` lines or files on one line; texture paths with backslashes and, when the exact name is
missing, a case-insensitive match in the same folder (warned, naming both names).

An OBJ without ``mtllib`` loads grey. A referenced MTL, texture or material that does not exist is
an InputError naming the file, unless ``missing_textures="grey"``: then a missing MTL or texture
renders the material's ``Kd`` (grey without an MTL) and the substitutions are listed in one
warning. A face index out of range is always an InputError.

``mtllib`` statements are read here only (``mtllib_arguments``, ``mtllib_files``): by the loader, by
the input-file listing of resume fingerprints (``obj_material_files``) and by the dry run's header
check (``obj_header``, from a streaming ``scan_obj``), so the three always agree on an OBJ's MTLs.

Speed and memory: one vectorized pass (newline scan on a few threads, statement kinds from each
line's first two bytes by table lookup) finds every line and its statement type. Consecutive runs
of ``v`` / ``vt`` / ``vn`` / ``f`` lines of one kind and one line format (a material's faces, the
vertices between them) are batched, up to ``_BATCH_BYTES`` of text, and each batch is parsed in one
call of pyarrow's CSV reader, on its reader threads (text spaced irregularly, with tabs, aligned
columns or inline comments, is made single-spaced first); runs are cut in pieces of at most
``_RUN_LINES`` lines, and relative, negative indices are resolved per run from the counts before
it. pyarrow checks every line's field count, so a batch whose lines differ (mixed polygon sizes
or corner formats, vertices with and without colours) is parsed run by run, and such a run line
by line. Parsed arrays are float32 / int32; distinct vertices are found by marking a table over
their index range where it is narrow (a material's vertices, stored together) instead of sorting.
"""

from __future__ import annotations

import os
import re
import shlex
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from omnibench.errors import InputError
from omnibench.scenes.base import HeaderFacts, MeshWarning, SceneMesh
from omnibench.scenes.texture_image import TextureImage

DEFAULT_GREY = (180, 180, 180)
#: What to do when an MTL or texture file is missing: raise, or render the material's Kd colour.
MISSING_TEXTURES = ("error", "grey")
_WS = re.compile(rb"[ \t]+")
_WS_STR = re.compile(r"[ \t]+")
_CONTINUATION = re.compile(rb"\\[ \t]*\n")

@dataclass
class Material:
    name: str
    kd: tuple[int, int, int] = DEFAULT_GREY
    texture_path: Path | None = None
    uv_offset: tuple[float, float] = (0.0, 0.0)
    uv_scale: tuple[float, float] = (1.0, 1.0)


@dataclass
class _Faces:
    v: list[np.ndarray] = field(default_factory=list)   # [n, 3] 0-based position indices
    vt: list[np.ndarray] = field(default_factory=list)  # [n, 3] 0-based texcoord indices, or -1
    vn: list[np.ndarray | None] = field(default_factory=list)  # [n, 3] 0-based normal indices, or None


# ----------------------------------------------------------------------------------------------
# MTL
# ----------------------------------------------------------------------------------------------

def parse_mtl(path: Path, missing_textures: str = "error", notes: list[str] | None = None) -> dict[str, Material]:
    """Materials of an MTL file: ``Kd`` and ``map_Kd`` (resolved to an existing file).

    missing_textures: ``"error"`` (a missing texture is an InputError) or ``"grey"`` (the material
    keeps its ``Kd``; the substitution is appended to ``notes``). Case-insensitive texture matches
    are appended to ``notes`` too."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"material file {path}: cannot read it ({e})") from e
    notes = [] if notes is None else notes
    mats: dict[str, Material] = {}
    cur: Material | None = None
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip() if not raw.lstrip().lower().startswith("map_") else raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = _WS_STR.split(line, maxsplit=1)
        key = parts[0].lower()
        rest = parts[1].strip() if len(parts) > 1 else ""
        if key == "newmtl":
            cur = Material(rest)
            mats[rest] = cur
        elif cur is None:
            continue
        elif key == "kd":
            try:
                vals = [float(x) for x in rest.split()[:3]]
            except ValueError:
                raise InputError(f"material file {path}, line {lineno}: bad Kd {rest!r}") from None
            if len(vals) == 1:
                vals = vals * 3
            cur.kd = tuple(int(np.clip(round(v * 255), 0, 255)) for v in vals[:3])  # type: ignore
        elif key == "map_kd":
            name, offset, scale = _map_options(rest)
            if not name:
                raise InputError(f"material file {path}, line {lineno}: map_Kd without a file name")
            cur.texture_path = _resolve_texture(path, name, lineno, missing_textures, notes)
            cur.uv_offset, cur.uv_scale = offset, scale
    return mats


def _map_options(rest: str) -> tuple[str, tuple[float, float], tuple[float, float]]:
    """Split ``map_Kd [-opt args...] file`` into the file name and the -o / -s uv transform."""
    nargs = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1, "-imfchan": 1,
             "-mm": 2, "-o": 3, "-s": 3, "-t": 3, "-texres": 1, "-type": 1}
    toks = rest.split()
    offset, scale = [0.0, 0.0], [1.0, 1.0]
    i = 0
    while i < len(toks) and toks[i].lower() in nargs:
        opt = toks[i].lower()
        n = nargs[opt]
        args = []
        j = i + 1
        # -o / -s / -t take 1-3 numbers
        while j < len(toks) and len(args) < n and _is_number(toks[j]):
            args.append(float(toks[j]))
            j += 1
        if n == 1 and j == i + 1 and j < len(toks) - 1:
            j += 1  # a non-numeric single argument (e.g. -clamp on, -imfchan r)
        if opt == "-o" and args:
            offset = [args[0], args[1] if len(args) > 1 else 0.0]
        if opt == "-s" and args:
            scale = [args[0], args[1] if len(args) > 1 else args[0]]
        i = j
    name = " ".join(toks[i:])
    return name, (offset[0], offset[1]), (scale[0], scale[1])


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _resolve_texture(mtl: Path, name: str, lineno: int, missing_textures: str = "error",
                     notes: list[str] | None = None) -> Path | None:
    """The texture file a ``map_Kd`` names: as written (backslashes read as separators), else its
    base name next to the MTL, else a case-insensitive match of either (noted). Missing: an
    InputError, or None with ``missing_textures="grey"`` (noted)."""
    name = name.strip().strip('"').replace("\\", "/")
    cand = Path(name)
    tries = [cand] if cand.is_absolute() else [mtl.parent / cand, mtl.parent / cand.name]
    for t in tries:
        if t.is_file():
            return t
    for t in tries:
        found = _case_insensitive(t)
        if found is not None:
            if notes is not None:
                notes.append(f"texture {name!r} (map_Kd in {mtl.name}, line {lineno}) matched {found} "
                             f"by letter case only")
            return found
    if missing_textures == "grey":
        if notes is not None:
            notes.append(f"texture file {tries[0]} not found (map_Kd in {mtl}, line {lineno}): rendered "
                         f"with the material's Kd")
        return None
    raise InputError(f"texture file {tries[0]} not found (map_Kd in {mtl}, line {lineno}); pass "
                     f"--missing-textures grey to render the material's Kd colour instead")


def _case_insensitive(path: Path) -> Path | None:
    """``path`` with every component matched case-insensitively on disk, or None (first match in
    sorted order when several names differ only in case)."""
    cur = Path(path.anchor) if path.is_absolute() else Path(".")
    parts = path.parts[1:] if path.is_absolute() else path.parts
    for i, part in enumerate(parts):
        nxt = cur / part
        if not nxt.exists():
            try:
                names = sorted(p.name for p in cur.iterdir() if p.name.lower() == part.lower())
            except OSError:
                return None
            if not names:
                return None
            nxt = cur / names[0]
        cur = nxt
    return cur if cur.is_file() else None


def load_texture(path: Path) -> np.ndarray:
    """Decode an image file as uint8 [h, w, 3] sRGB, row 0 at the top (alpha dropped)."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.load()
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                arr = np.asarray(im, dtype=np.float64)
                arr = np.clip(arr / (256.0 if arr.max() > 255 else 1.0), 0, 255).astype(np.uint8)
                return np.ascontiguousarray(np.repeat(arr[..., None], 3, axis=2))
            return np.ascontiguousarray(np.asarray(im.convert("RGB"), dtype=np.uint8))
    except FileNotFoundError:
        raise InputError(f"texture file {path} not found") from None
    except Exception as e:
        raise InputError(f"texture file {path}: cannot decode image ({type(e).__name__}: {e})") from e


# ----------------------------------------------------------------------------------------------
# mtllib: the one reader of material-library statements (the loader, the input-file listing of
# resume fingerprints and the dry run's header check all go through it)
# ----------------------------------------------------------------------------------------------

#: ``mtllib`` as a word, then its argument up to the line end; a literal first so the search is fast
#: (``mtllib_arguments`` keeps the matches that start a line)
_MTLLIB = re.compile(rb"mtllib(?![^ \t\r\n])[ \t]*([^\r\n]*)")
_SCAN_BLOCK = 64 << 20   # bytes per read of the header scan: bounds its memory on huge scans


def mtllib_arguments(text: bytes) -> list[str]:
    """The argument of every ``mtllib`` statement in ``text`` (whole OBJ lines), in file order,
    decoded as UTF-8 and stripped; a bare ``mtllib`` gives ``""``."""
    out = []
    for m in _MTLLIB.finditer(text):
        line_start = text.rfind(b"\n", 0, m.start()) + 1
        if not text[line_start:m.start()].strip(b" \t"):   # only indentation before it
            out.append(m.group(1).decode("utf-8", "replace").strip())
    return out


@dataclass(frozen=True)
class MtlLib:
    """One material file an ``mtllib`` statement names.

    name: as written; path: the file read (``found``), else where it was looked for;
    case_only: found only by a case-insensitive match of the name in its folder; outside: the name
    leaves the OBJ's folder (absolute, or ``..`` past it), so it is neither read nor listed."""

    name: str
    path: Path
    found: bool
    case_only: bool = False
    outside: bool = False

    def problem(self, obj: Path) -> str:
        """Why this file is not read (``found`` is False), naming the OBJ."""
        if self.outside:
            return (f"mtllib {self.name!r} in OBJ file {obj} names a file outside the OBJ's folder; material "
                    f"files are read only from the OBJ's folder and below (not read)")
        return f"material file {self.path} not found (mtllib in OBJ file {obj})"


def _leaves_folder(name: str) -> bool:
    """A material name that is absolute or climbs out of the OBJ's folder (judged on the text)."""
    norm = os.path.normpath(name.replace("\\", "/"))
    return os.path.isabs(norm) or norm == ".." or norm.startswith("../")


def mtllib_files(obj: Path, argument: str) -> list[MtlLib]:
    """The material files one ``mtllib`` argument names, relative to the OBJ's folder: the whole
    argument when it is one existing file name (names may hold spaces), else its shell-split
    words (several files on one line). Backslashes are read as separators; a name missing as
    written is matched case-insensitively; a name that leaves the OBJ's folder is never looked at
    (``outside``)."""
    whole = obj.parent / argument.replace("\\", "/")
    names = [argument] if argument and not _leaves_folder(argument) and whole.is_file() else _split_names(argument)
    out = []
    for name in names:
        mtl = obj.parent / name.replace("\\", "/")
        if _leaves_folder(name):
            out.append(MtlLib(name, mtl, False, outside=True))
            continue
        if mtl.is_file():
            out.append(MtlLib(name, mtl, True))
            continue
        found = _case_insensitive(mtl)
        out.append(MtlLib(name, found, True, True) if found is not None else MtlLib(name, mtl, False))
    return out


class ObjScan(NamedTuple):
    """What a streaming read of an OBJ finds: ``faces`` (face lines; an n-gon counts once) and
    the ``mtllib`` arguments."""

    faces: int
    mtllibs: list[str]


def scan_obj(path: Path) -> ObjScan:
    """Face lines and ``mtllib`` arguments of an OBJ, read in 64 MB blocks cut at line ends
    (nothing is parsed into arrays: cheap on multi-gigabyte scans)."""
    faces, libs = 0, []
    buf = b"\n"   # every block starts with the newline that ends the previous line
    with open(path, "rb") as fh:
        while True:
            chunk = fh.read(_SCAN_BLOCK)
            if not chunk:
                break
            buf += chunk
            cut = buf.rfind(b"\n")
            if cut > 0:
                faces += buf.count(b"\nf ", 0, cut) + buf.count(b"\nf\t", 0, cut)
                libs += mtllib_arguments(buf[:cut])
                buf = buf[cut:]
    faces += buf.count(b"\nf ") + buf.count(b"\nf\t")
    libs += mtllib_arguments(buf)
    return ObjScan(faces, libs)


def obj_material_files(path: Path) -> list[Path]:
    """The material files an OBJ's ``mtllib`` statements name that exist, in file order."""
    return [ref.path for lib in scan_obj(path).mtllibs for ref in mtllib_files(path, lib) if ref.found]


def obj_header(path: Path) -> HeaderFacts:
    """Face count and distinct ``map_Kd`` texture sizes of an OBJ from a streaming read and its MTL
    files, without building the mesh; a missing MTL or texture, an image that does not decode or
    a file without faces is an InputError, as loading would be."""
    scan = scan_obj(path)
    if scan.faces == 0:
        raise InputError(f"OBJ file {path}: empty mesh (no faces)")
    textures: dict[Path, tuple[int, int]] = {}
    for lib in scan.mtllibs:
        for ref in mtllib_files(path, lib):
            if not ref.found:
                raise InputError(ref.problem(path))
            for mat in parse_mtl(ref.path).values():
                if mat.texture_path is not None and mat.texture_path not in textures:
                    textures[mat.texture_path] = TextureImage.from_file(mat.texture_path).size
    return HeaderFacts(scan.faces, list(textures.values()), path.stat().st_size)


# ----------------------------------------------------------------------------------------------
# OBJ
# ----------------------------------------------------------------------------------------------

_K_V, _K_VT, _K_F, _K_USEMTL, _K_MTLLIB, _K_VN, _K_INDENTED = 1, 2, 3, 4, 5, 6, 7


_SCAN_CHUNK = 1 << 24   # bytes per scan step: bounds a scan thread's temporary mask to 16 MiB
_SCAN_THREADS = 4       # newline scans run on at most this many threads (numpy releases the GIL)


def _byte_positions(data: bytes, byte: int, lead: bool = False) -> np.ndarray:
    """Offsets of every ``byte`` in ``data`` (int32 under 2 GiB, else int64), scanned in chunks on
    up to ``_SCAN_THREADS`` threads, so each temporary mask stays at most 16 MiB; ``lead``: offsets
    + 1 with a leading 0 (line starts for ``byte`` = newline)."""
    from omnibench.provenance import usable_cpus

    arr = np.frombuffer(data, np.uint8)
    idx = np.int32 if len(arr) < 2**31 - 2 else np.int64
    shift = 1 if lead else 0

    def chunk(lo: int) -> np.ndarray:
        hit = np.flatnonzero(arr[lo:lo + _SCAN_CHUNK] == byte).astype(idx)
        hit += lo + shift
        return hit

    chunks = range(0, len(arr), _SCAN_CHUNK)
    threads = min(_SCAN_THREADS, usable_cpus(), len(chunks))
    if threads > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="omnibench-scan") as pool:
            parts = list(pool.map(chunk, chunks))
    else:
        parts = [chunk(lo) for lo in chunks]
    if lead:
        parts.insert(0, np.zeros(1, idx))
    return np.concatenate(parts) if parts else np.zeros(0, idx)


def _kind_table() -> np.ndarray:
    """Statement kind by a line's first two bytes (index ``first * 256 + second``)."""
    table = np.zeros(1 << 16, np.int8)
    first = lambda c: slice(ord(c) << 8, (ord(c) + 1) << 8)  # noqa: E731  (every second byte)
    table[first("u")] = _K_USEMTL
    table[first("m")] = _K_MTLLIB
    table[first(" ")] = table[first("\t")] = _K_INDENTED
    for second in (" ", "\t"):
        table[(ord("v") << 8) | ord(second)] = _K_V
        table[(ord("f") << 8) | ord(second)] = _K_F
    table[(ord("v") << 8) | ord("t")] = _K_VT
    table[(ord("v") << 8) | ord("n")] = _K_VN
    return table


_KINDS_BY_BYTES = _kind_table()


def _line_kinds(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(start, end, kind) of every line, from a vectorized scan for newlines and first bytes.

    kind: 1 ``v``, 2 ``vt``, 3 ``f``, 4 ``u...`` (usemtl), 5 ``m...`` (mtllib), 6 ``vn``, 7 a line
    starting with a space or tab, 0 anything else. Offsets are int32 for files under 2 GiB (int64
    above); the newline scan runs in chunks so its temporary arrays stay small next to the file itself."""
    arr = np.frombuffer(data, np.uint8)
    n = len(arr)
    starts = _byte_positions(data, 10, lead=True)
    ends = np.empty_like(starts)
    ends[:-1] = starts[1:] - 1
    ends[-1] = n
    # first two bytes of every line; only the last two starts can reach the end of the data
    code = np.full(len(starts), 10 << 8 | 10, np.uint16)
    k = max(len(starts) - 2, 0)
    code[:k] = arr[starts[:k]]
    code[:k] <<= 8
    code[:k] |= arr[starts[:k] + 1]             # < n: a start before the last two has 2+ bytes after it
    for i in range(k, len(starts)):
        c0 = arr[starts[i]] if starts[i] < n else 10
        c1 = arr[starts[i] + 1] if starts[i] + 1 < n else 10
        code[i] = int(c0) << 8 | int(c1)
    return starts, ends, _KINDS_BY_BYTES[code]


_RUN_LINES = 1 << 19   # lines parsed as one block at most: bounds the parse's temporaries on huge runs


def _runs(kind: np.ndarray) -> list[tuple[int, int, int]]:
    """Maximal runs of equal kind as (kind, first line, last line), each cut into pieces of at
    most ``_RUN_LINES`` lines (a piece parses as the run would: no statement between them)."""
    if len(kind) == 0:
        return []
    cuts = np.flatnonzero(np.diff(kind)) + 1
    first = np.concatenate([[0], cuts])
    last = np.concatenate([cuts - 1, [len(kind) - 1]])
    return [(int(kind[f]), a, min(a + _RUN_LINES, int(l) + 1) - 1) for f, l in zip(first, last) if kind[f] != 0
            for a in range(int(f), int(l) + 1, _RUN_LINES)]


_TABLE_BLOCK = 1 << 20   # pyarrow's block: a batch of text splits into several, parsed on its reader threads


def _table(block: bytes, n: int, cols: int, dtype) -> np.ndarray | None:
    """The ``n`` lines of ``block`` as [n, cols] numbers of ``dtype`` (float64 or int32) when every
    line is its statement word and exactly ``cols`` numbers, each separated by one space; else None.

    pyarrow's CSV reader parses such regular text many times faster than Python and gives the
    same numbers (decimal text correctly rounded), on its reader threads when the text spans
    several of its blocks. It checks every line's field count, so a line with other counts, tabs,
    repeated or trailing spaces, text it reads as null or rejects, or an int32 overflow gives
    None (:func:`_regular_table` then makes the spacing regular and tries again)."""
    if b"\t" in block:
        return None
    import pyarrow as pa
    import pyarrow.csv as pacsv

    dtype = np.dtype(dtype)
    names = [f"c{i}" for i in range(cols + 1)]
    typ = pa.from_numpy_dtype(dtype)
    try:
        tab = pacsv.read_csv(
            pa.py_buffer(block),
            read_options=pacsv.ReadOptions(column_names=names, block_size=_TABLE_BLOCK),
            parse_options=pacsv.ParseOptions(delimiter=" ", quote_char=False, double_quote=False,
                                             escape_char=False),
            convert_options=pacsv.ConvertOptions(include_columns=names[1:],
                                                 column_types={c: typ for c in names[1:]}),
            memory_pool=pa.system_memory_pool())   # malloc's: what the parse frees goes back to the OS
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return None
    if tab.num_rows != n or any(col.null_count for col in tab.columns):
        return None
    out = np.empty((n, cols), dtype)
    for i, col in enumerate(tab.columns):
        row = 0
        for chunk in col.chunks:
            # from the value buffer itself: pyarrow's to_numpy imports pandas (≈ 0.7 s, once a process)
            m = len(chunk)
            out[row:row + m, i] = np.frombuffer(chunk.buffers()[1], dtype, count=m,
                                                offset=chunk.offset * dtype.itemsize)
            row += m
    return out


_SPACE_AT_LINE_EDGE = re.compile(rb" (?=\n)|(?<=\n) ")


def _regular_table(block: bytes, n: int, cols: int, dtype) -> np.ndarray | None:
    """:func:`_table`, and when it gives None, :func:`_table` of the text with its spacing made
    regular (runs of spaces and tabs one space, none at line ends: tabs, aligned columns, the blank
    left by an inline comment); None when the lines still are not ``cols`` numbers each."""
    tab = _table(block, n, cols, dtype)
    if tab is None:
        spaced = _SPACE_AT_LINE_EDGE.sub(b"", _WS.sub(b" ", block)).strip(b" ")
        if spaced != block:
            tab = _table(spaced, n, cols, dtype)
    return tab


def _float_run(block: bytes, n: int, min_cols: int, path: Path, what: str) -> np.ndarray:
    """n lines of ``v|vt|vn x y ...`` -> [n, k] (k >= min_cols): one table when every line has the
    first line's count, else line by line (all values when every line has as many, else the first
    ``min_cols`` of each line)."""
    k = len(block.split(b"\n", 1)[0].split()) - 1
    if k >= min_cols:
        tab = _regular_table(block, n, k, np.float64)
        if tab is not None:
            return tab
    rows = []
    for ln in block.split(b"\n"):
        try:
            v = [float(x) for x in ln.split()[1:]]
        except ValueError:
            raise InputError(f"OBJ file {path}: bad {what} line {ln[:60]!r}") from None
        if len(v) < min_cols:
            raise InputError(f"OBJ file {path}: {what} line with {len(v)} values: {ln[:60]!r}")
        rows.append(v)
    if any(len(r) != len(rows[0]) for r in rows):
        rows = [r[:min_cols] for r in rows]
    return np.asarray(rows, np.float64)


class _FaceFormat(NamedTuple):
    """The corner format of a face line: corners (3 or 4), slashes a corner, whether it names a texcoord."""

    corners: int
    slashes: int
    has_vt: bool

    @property
    def fields(self) -> int:
        """Indices a corner: position (+ texcoord) (+ normal)."""
        return 1 + int(self.has_vt) + int(self.slashes == 2)


def _face_format(first_line: bytes) -> _FaceFormat | None:
    """The format of a face line (``f`` and its corners), None when not a triangle or a quad."""
    corners = first_line.split()[1:]
    if len(corners) not in (3, 4):
        return None
    slashes = corners[0].count(b"/")
    fields = corners[0].split(b"/")
    return _FaceFormat(len(corners), slashes, slashes >= 1 and len(fields) > 1 and fields[1] != b"")


def _face_table(block: bytes, n: int, fmt: _FaceFormat) -> np.ndarray | None:
    """The ``n`` face lines of ``block`` as their 1-based / negative indices [n, corners * fields]
    (int32), or None unless every line has ``fmt``'s corners and slashes (the slash count is a quick
    first test; the table's per-line field count is the exact one)."""
    if block.count(b"/") != n * fmt.corners * fmt.slashes:
        return None
    bare_normals = fmt.slashes == 2 and not fmt.has_vt   # ``v//vn``
    # elsewhere an empty field (``//``) leaves a null: no table
    if bare_normals and block.count(b"//") != n * fmt.corners:
        return None
    body = (block.replace(b"//", b"/") if bare_normals else block).replace(b"/", b" ")
    return _regular_table(body, n, fmt.corners * fmt.fields, np.int32)


def _absolute(idx: np.ndarray, defined: int) -> np.ndarray:
    """OBJ indices (1-based, or negative: relative to the ``defined`` entries before the line) as 0-based."""
    if idx.size and idx.min() > 0:
        return idx - 1
    return np.where(idx > 0, idx - 1, defined + idx)


def _face_indices(idx: np.ndarray, fmt: _FaceFormat, seen: tuple[int, int, int]):
    """The corner indices ``idx`` [n, corners * fields] of faces in format ``fmt`` as 0-based (v [m, 3],
    vt [m, 3] or None, vn [m, 3] or None), each quad as (0, 1, 2), (0, 2, 3). ``seen``: the v / vt / vn
    counts before the faces' run (relative indices)."""
    nv, nvt, nvn = seen
    idx = idx.reshape(len(idx), fmt.corners, fmt.fields)
    v = _absolute(idx[:, :, 0], nv)
    vt = _absolute(idx[:, :, 1], nvt) if fmt.has_vt else None
    vn = _absolute(idx[:, :, fmt.fields - 1], nvn) if fmt.slashes == 2 else None
    if fmt.corners == 4:   # a quad's two triangles one after the other, as the fan of a polygon
        v, vt, vn = (None if a is None else a[:, [0, 1, 2, 0, 2, 3]].reshape(-1, 3) for a in (v, vt, vn))
    return v, vt, vn


def _faces_fast(block: bytes, n: int, nv: int, nvt: int, nvn: int):
    """Vectorized parse of n face lines if all are triangles (or all quads) in one corner format.

    nv / nvt / nvn: positions / texcoords / normals defined before these lines (for negative,
    relative indices). Returns 0-based (v [m, 3], vt [m, 3] or None, vn [m, 3] or None), or None
    to use the line-by-line path."""
    fmt = _face_format(block.split(b"\n", 1)[0])
    idx = None if fmt is None else _face_table(block, n, fmt)
    return None if idx is None else _face_indices(idx, fmt, (nv, nvt, nvn))


def _faces_slow(lines: list[bytes], nv: int, nvt: int, nvn: int, path: Path,
                skipped: dict[str, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Line by line: polygons fan-triangulated; negative indices relative to nv / nvt / nvn (the
    counts defined before these lines); a missing texcoord / normal index is -1. Lines are face
    bodies without the leading ``f``; faces with fewer than three corners are skipped and counted
    in ``skipped["short"]``."""
    vs, ts, ns = [], [], []
    for ln in lines:
        cs = ln.split()
        if len(cs) < 3:
            skipped["short"] = skipped.get("short", 0) + 1
            continue
        pv, pt, pn = [], [], []
        for c in cs:
            parts = c.split(b"/")
            try:
                a = int(parts[0])
                b = int(parts[1]) if len(parts) > 1 and parts[1] else 0
                d = int(parts[2]) if len(parts) > 2 and parts[2] else 0
            except ValueError:
                raise InputError(f"OBJ file {path}: bad face line {ln[:60]!r}") from None
            pv.append(a - 1 if a > 0 else nv + a)
            pt.append((b - 1 if b > 0 else nvt + b) if b != 0 else -1)
            pn.append((d - 1 if d > 0 else nvn + d) if d != 0 else -1)
        for j in range(1, len(cs) - 1):
            vs.append((pv[0], pv[j], pv[j + 1]))
            ts.append((pt[0], pt[j], pt[j + 1]))
            ns.append((pn[0], pn[j], pn[j + 1]))
    return (np.asarray(vs, np.int64).reshape(-1, 3), np.asarray(ts, np.int64).reshape(-1, 3),
            np.asarray(ns, np.int64).reshape(-1, 3))


def _index32(idx: np.ndarray, defined: int, path: Path) -> np.ndarray:
    """0-based indices as int32; anything outside [-1, 2**31) is out of range for any real file
    (reported against the ``defined`` count so far)."""
    if idx.size and (idx.min() < -1 or idx.max() >= 2**31 - 1):
        raise InputError(f"OBJ file {path}: face index out of range ({int(idx.min()) + 1}..{int(idx.max()) + 1} "
                         f"with {defined} defined before the face)")
    return idx.astype(np.int32, copy=False)


def _drop_degenerate(v: np.ndarray, vt: np.ndarray | None, vn: np.ndarray | None, skipped: dict[str, int]):
    """Drop triangles with a repeated position index (zero area by construction), counting them."""
    bad = (v[:, 0] == v[:, 1]) | (v[:, 1] == v[:, 2]) | (v[:, 0] == v[:, 2])
    n = int(np.count_nonzero(bad))
    if n == 0:
        return v, vt, vn
    skipped["repeated"] = skipped.get("repeated", 0) + n
    keep = ~bad
    return v[keep], (vt[keep] if vt is not None else None), (vn[keep] if vn is not None else None)


_FEW = 256   # occurrences found one by one (memchr) before a vectorized scan pays


def _few_positions(data: bytes, byte: bytes) -> np.ndarray | None:
    """Offsets of ``byte`` in ``data`` when it occurs at most ``_FEW`` times (a file's header
    comments), else None."""
    found: list[int] = []
    at = data.find(byte)
    while at >= 0:
        if len(found) == _FEW:
            return None
        found.append(at)
        at = data.find(byte, at + 1)
    return np.asarray(found, np.int64)


def _strip_inline_comments(data: bytes, starts: np.ndarray, ends: np.ndarray, kind: np.ndarray) -> bytes:
    """Blank ``# ...`` tails of ``v`` / ``vt`` / ``f`` lines (whole comment lines are kind 0 already)."""
    hashes = _few_positions(data, b"#")
    if hashes is None:
        hashes = _byte_positions(data, 35)
    if hashes.size == 0:
        return data
    line = np.searchsorted(starts, hashes, side="right") - 1
    hit = np.isin(kind[line], (_K_V, _K_VT, _K_VN, _K_F))
    if not hit.any():
        return data
    buf = bytearray(data)
    last_line = -1
    for h, ln in zip(hashes[hit], line[hit]):
        if ln != last_line:  # the first '#' of a line starts its comment
            buf[h:ends[ln]] = b" " * (ends[ln] - h)
            last_line = ln
    return bytes(buf)


def _skip_message(path: Path, skipped: dict[str, int], notes: list[str]) -> str:
    parts = []
    if skipped.get("short"):
        parts.append(f"skipped {skipped['short']} face(s) with fewer than 3 corners")
    if skipped.get("repeated"):
        parts.append(f"skipped {skipped['repeated']} triangle(s) with a repeated corner")
    return f"OBJ file {path}: " + "; ".join(parts + notes)


class _ObjText(NamedTuple):
    """An OBJ's text after the line-level fixes, with each line's byte span and statement kind."""

    data: bytes
    starts: np.ndarray
    ends: np.ndarray
    kind: np.ndarray

    def line(self, i: int) -> bytes:
        return self.data[self.starts[i]:self.ends[i]]


class _MaterialUses(NamedTuple):
    """The ``usemtl`` lines: their line numbers (sorted) and names; ``active`` False when the file
    names no ``mtllib`` (every face then loads grey, whatever it ``usemtl``s)."""

    active: bool
    lines: np.ndarray
    names: list[str]


@dataclass
class _VertexParts:
    """Per run of ``v`` / ``vt`` / ``vn`` lines, its parsed arrays (concatenated once parsing ends)."""

    positions: list[np.ndarray] = field(default_factory=list)
    colors: list[np.ndarray | None] = field(default_factory=list)
    uvs: list[np.ndarray] = field(default_factory=list)
    normals: list[np.ndarray] = field(default_factory=list)


def load_obj(path: str | Path, missing_textures: str = "error") -> list[SceneMesh]:
    """Read an OBJ (+ MTL, textures) into one SceneMesh per material, in the file's frame.

    missing_textures: ``"error"`` or ``"grey"`` (see the module docstring). Skipped faces and
    every substitution are reported in one :class:`~omnibench.scenes.base.MeshWarning`."""
    path = Path(path)
    if missing_textures not in MISSING_TEXTURES:
        raise InputError(f"missing_textures must be one of {', '.join(MISSING_TEXTURES)}, got {missing_textures!r}")
    skipped: dict[str, int] = {}
    notes: list[str] = []
    text = _read_obj_text(path)
    materials, uses = _obj_materials(path, text, missing_textures, notes)
    parts, faces, order = _parse_statements(path, text, uses, skipped)
    del text   # the text is parsed: free it before textures are decoded
    positions = np.concatenate(parts.positions) if parts.positions else np.zeros((0, 3), np.float32)
    parts.positions.clear()
    colors = None
    if parts.colors and all(c is not None for c in parts.colors):
        colors = np.concatenate(parts.colors)
    uvs = np.concatenate(parts.uvs) if parts.uvs else np.zeros((0, 2), np.float32)
    parts.uvs.clear()
    normals = np.concatenate(parts.normals) if parts.normals else np.zeros((0, 3), np.float32)
    meshes = _assemble(path, faces, order, materials, positions, colors, uvs, normals, notes)
    if skipped or notes:
        warnings.warn(_skip_message(path, skipped, notes), MeshWarning, stacklevel=2)
    return meshes


def _read_obj_text(path: Path) -> _ObjText:
    """The file's bytes with CRLF / CR line ends made LF, ``\\`` continuations joined, indented
    statements un-indented and inline comments blanked, and its line table."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(f"OBJ file {path}: cannot read it ({e})") from e
    if b"\r" in data:
        data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    # a backslash at the end of a line continues the statement on the next line (one byte is found
    # far faster than the two-byte pattern)
    if b"\\" in data and _CONTINUATION.search(data):
        data = _CONTINUATION.sub(b" ", data)
    starts, ends, kind = _line_kinds(data)
    # statements indented by whitespace are legal but rare: check the indented lines only
    for i in np.flatnonzero(kind == _K_INDENTED):
        if data[starts[i]:ends[i]].lstrip()[:1] in (b"v", b"f", b"u", b"m"):
            data = b"\n".join(ln.strip() for ln in data.split(b"\n"))
            starts, ends, kind = _line_kinds(data)
            break
    if b"#" in data:
        stripped = _strip_inline_comments(data, starts, ends, kind)
        if stripped is not data:
            data = stripped
            starts, ends, kind = _line_kinds(data)
        del stripped   # (a second reference to the text would keep it alive past the parse)
    return _ObjText(data, starts, ends, kind)


def _obj_materials(path: Path, text: _ObjText, missing_textures: str,
                   notes: list[str]) -> tuple[dict[str, Material], _MaterialUses]:
    """The materials of every ``mtllib`` file (a missing file or an undefined ``usemtl`` material
    is an error, or grey under ``missing_textures="grey"``, noted in ``notes``) and the
    ``usemtl`` lines."""
    materials: dict[str, Material] = {}
    libs = [a for i in np.flatnonzero(text.kind == _K_MTLLIB) for a in mtllib_arguments(text.line(i))]
    for lib in libs:
        for ref in mtllib_files(path, lib):
            if ref.case_only:
                notes.append(f"material file {ref.name!r} (mtllib) matched {ref.path} by letter case only")
            elif not ref.found:
                if missing_textures == "grey":
                    notes.append(f"{ref.problem(path)}: its materials render grey")
                    continue
                raise InputError(f"{ref.problem(path)}; pass --missing-textures grey to render its "
                                 f"materials grey instead")
            materials.update(parse_mtl(ref.path, missing_textures, notes))
    use_materials = bool(libs)
    use_idx = np.array([i for i in np.flatnonzero(text.kind == _K_USEMTL) if text.line(i).startswith(b"usemtl")],
                       np.int64)
    use_names = [text.line(i)[6:].strip().decode("utf-8", "replace") for i in use_idx]
    undefined = sorted({n for n in use_names if n and n not in materials}) if use_materials else []
    if undefined and missing_textures == "grey":
        for n in undefined:
            materials[n] = Material(n)
        notes.append(f"material(s) {', '.join(map(repr, undefined))} not defined in the MTL file(s): rendered grey")
    return materials, _MaterialUses(use_materials, use_idx, use_names)


_BATCH_BYTES = 1 << 23   # text of consecutive same-format runs parsed in one table call at most (8 blocks)


@dataclass
class _Batch:
    """Runs of one statement kind in one line format, parsed in one table call: one call over many
    short runs (a material's faces, its vertices) lets pyarrow spread its blocks over its threads and
    pays its per-call cost once. ``spans``: each run's byte span in the text; ``lines``: its line
    count; ``runs``: per run what its parse needs besides the text (faces: the v / vt / vn counts
    before the run and its material key)."""

    kind: int
    form: object
    spans: list[tuple[int, int]] = field(default_factory=list)
    lines: list[int] = field(default_factory=list)
    runs: list[object] = field(default_factory=list)
    nbytes: int = 0

    def text(self, data: bytes) -> bytes:
        if len(self.spans) == 1:
            a, b = self.spans[0]
            return data[a:b]
        view = memoryview(data)
        return b"\n".join(view[a:b] for a, b in self.spans)

    def blocks(self, data: bytes):
        """Each run's own text, line count and facts, for the run-by-run fallback."""
        return [(data[a:b], n, run) for (a, b), n, run in zip(self.spans, self.lines, self.runs)]


_NUMBER_KINDS = {_K_V: (3, "vertex"), _K_VT: (2, "texcoord"), _K_VN: (3, "normal")}


def _parse_statements(path: Path, text: _ObjText, uses: _MaterialUses,
                      skipped: dict[str, int]) -> tuple[_VertexParts, dict[str, _Faces], list[str]]:
    """Parse the ``v`` / ``vt`` / ``vn`` / ``f`` runs, batching consecutive runs of one kind and line
    format (at most ``_BATCH_BYTES`` of text a batch); each kind's batches are parsed in file order.

    Returns the vertex arrays (file frame), the 0-based face indices of each material (the key
    ``""`` for faces without one) and the materials in the order their first face appears.
    Skipped faces are counted in ``skipped``."""
    nv_seen = nvt_seen = nvn_seen = 0   # positions / texcoords / normals so far (relative indices)
    parts = _VertexParts()
    faces: dict[str, _Faces] = {}
    order: list[str] = []
    pending: dict[int, _Batch] = {}

    def flush(batch: _Batch) -> None:
        if batch.kind == _K_F:
            for key, face_run in _parse_face_batch(path, text.data, batch, skipped):
                if key not in faces:
                    faces[key] = _Faces()
                    order.append(key)
                fv, ft, fn = face_run
                faces[key].v.append(fv)
                faces[key].vt.append(ft if ft is not None else np.full_like(fv, -1))
                faces[key].vn.append(fn)
        else:
            for arr in _parse_number_batch(path, text.data, batch):
                if batch.kind == _K_V:
                    parts.positions.append(arr[:, :3].astype(np.float32))
                    parts.colors.append(arr[:, 3:6] if arr.shape[1] >= 6 else None)
                elif batch.kind == _K_VT:
                    parts.uvs.append(arr[:, :2].astype(np.float32))
                else:
                    parts.normals.append(arr[:, :3].astype(np.float32))

    for k, a, b in _runs(text.kind):
        if k != _K_F and k not in _NUMBER_KINDS:
            continue
        n = b - a + 1
        span = (int(text.starts[a]), int(text.ends[b]))
        line_end = text.data.find(b"\n", span[0], span[1])
        first = text.data[span[0]:span[1] if line_end < 0 else line_end]
        run: object = None
        if k == _K_F:
            j = int(np.searchsorted(uses.lines, a)) - 1
            run = ((nv_seen, nvt_seen, nvn_seen), uses.names[j] if (j >= 0 and uses.active) else "")
            form: object = _face_format(first)
        else:
            form = len(first.split()) - 1
        batch = pending.get(k)
        if batch is not None and (batch.form != form or batch.nbytes + span[1] - span[0] > _BATCH_BYTES
                                  or form is None):
            flush(pending.pop(k))
            batch = None
        if batch is None:
            batch = pending[k] = _Batch(k, form)
        batch.spans.append(span)
        batch.lines.append(n)
        batch.runs.append(run)
        batch.nbytes += span[1] - span[0] + 1
        if k == _K_V:
            nv_seen += n
        elif k == _K_VT:
            nvt_seen += n
        elif k == _K_VN:
            nvn_seen += n
    for batch in pending.values():
        flush(batch)
    return parts, faces, order


def _parse_number_batch(path: Path, data: bytes, batch: _Batch) -> list[np.ndarray]:
    """A batch of ``v`` / ``vt`` / ``vn`` runs as float64 arrays in file order: one table when every
    line has the batch's count, else run by run (:func:`_float_run`; bad lines are InputErrors)."""
    min_cols, what = _NUMBER_KINDS[batch.kind]
    if batch.form >= min_cols:
        tab = _regular_table(batch.text(data), sum(batch.lines), batch.form, np.float64)
        if tab is not None:
            return [tab]
    return [_float_run(block, n, min_cols, path, what) for block, n, _ in batch.blocks(data)]


def _parse_face_batch(path: Path, data: bytes, batch: _Batch, skipped: dict[str, int]):
    """A batch of face runs as (material key, int32 0-based (v, vt or None, vn or None) [m, 3]) per
    run that keeps a triangle, in file order: one table when every line has the batch's format, else
    run by run."""
    idx = None
    if batch.form is not None and len(batch.spans) > 1:
        idx = _face_table(batch.text(data), sum(batch.lines), batch.form)
    if idx is None:
        runs = ((key, _face_run(path, block, n, seen, skipped)) for block, n, (seen, key) in batch.blocks(data))
        return [(key, r) for key, r in runs if r is not None]
    out, row = [], 0
    for n, (seen, key) in zip(batch.lines, batch.runs):
        r = _finished_faces(path, *_face_indices(idx[row:row + n], batch.form, seen), seen, skipped)
        row += n
        if r is not None:
            out.append((key, r))
    return out


def _face_run(path: Path, block: bytes, n: int, seen: tuple[int, int, int], skipped: dict[str, int]):
    """The ``n`` face lines of ``block`` as int32 0-based (position, texcoord or None, normal or
    None) index arrays [m, 3] after fan triangulation, with degenerate triangles dropped; None
    when no triangle is left. ``seen``: the v / vt / vn counts before the run (relative indices)."""
    fast = _faces_fast(block, n, *seen)
    if fast is None:
        fast = _faces_slow([ln.strip()[1:] for ln in block.split(b"\n")], *seen, path, skipped)
    return _finished_faces(path, *fast, seen, skipped)


def _finished_faces(path: Path, fv: np.ndarray, ft: np.ndarray | None, fn: np.ndarray | None,
                    seen: tuple[int, int, int], skipped: dict[str, int]):
    """0-based face indices with degenerate triangles dropped (counted in ``skipped``), as int32;
    None when no triangle is left."""
    fv, ft, fn = _drop_degenerate(fv, ft, fn, skipped)
    if len(fv) == 0:
        return None
    nv_before, nvt_before, nvn_before = seen
    # int32 indices: half the memory of int64; bounds are checked in _assemble
    fv = _index32(fv, nv_before, path)
    ft = None if ft is None else _index32(ft, nvt_before, path)
    fn = None if fn is None or (fn < 0).any() else _index32(fn, nvn_before, path)
    return fv, ft, fn


def _split_names(s: str) -> list[str]:
    try:
        return shlex.split(s)
    except ValueError:
        return s.split()


_MARK_SPAN = 4   # keys spanning at most this many times their count are compacted by marking, not sorting


def _compact(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``numpy.unique(keys, return_inverse=True)`` for 1-D non-negative integer keys: the sorted
    distinct keys (int64) and each key's index among them (int32). Keys spanning a range of at
    most a few times their count (a material's vertices, which files store together) are marked
    in a table over that range instead of sorted."""
    if keys.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int32)
    lo, hi = int(keys.min()), int(keys.max())
    if hi - lo + 1 > _MARK_SPAN * keys.size + 1024:
        uniq, inv = np.unique(keys, return_inverse=True)
        return uniq.astype(np.int64, copy=False), inv.astype(np.int32)
    local = keys - lo
    mark = np.zeros(hi - lo + 1, bool)
    mark[local] = True
    rank = np.cumsum(mark, dtype=np.int32)
    rank -= 1
    return np.flatnonzero(mark) + lo, rank[local]


def _compact_pairs(a: np.ndarray, b: np.ndarray, nb: int) -> tuple[np.ndarray, np.ndarray]:
    """``_compact(a * nb + b)`` for 1-D index arrays a, b (0 <= b < nb): the distinct (a, b) pairs as
    sorted keys ``a * nb + b`` and each pair's index among them. When each a comes with one b (a
    position with one texcoord, the usual case) the pairs sort as their a and need no sort of
    their own; otherwise the pairs are ranked on both indices compacted first."""
    ua, ia = _compact(a)
    b_of_a = np.zeros(len(ua), np.int64)
    b_of_a[ia] = b
    if np.array_equal(b_of_a[ia], b):
        return ua * nb + b_of_a, ia
    ub, ib = _compact(b)
    local, inv = _compact(ia.astype(np.int64) * len(ub) + ib)
    return ua[local // len(ub)] * nb + ub[local % len(ub)], inv


def _assemble(path: Path, faces: dict[str, _Faces], order: list[str], materials: dict[str, Material],
              positions: np.ndarray, colors: np.ndarray | None, uvs: np.ndarray, normals: np.ndarray,
              notes: list[str]) -> list[SceneMesh]:
    """One SceneMesh per material (and per uv / no-uv part). A vertex is a distinct (position,
    texcoord) pair, or (position, texcoord, normal) triple when every face of the material names
    a normal (``vn``): those become the mesh's shading normals."""
    from omnibench.scenes.colors import colors_to_u8

    nv, nvt, nvn = len(positions), len(uvs), len(normals)
    tex_cache: dict[Path, np.ndarray] = {}
    meshes: list[SceneMesh] = []
    for key in order:
        fv = np.concatenate(faces[key].v)
        ft = np.concatenate(faces[key].vt)
        fn = None
        if nvn and all(x is not None for x in faces[key].vn):
            fn = np.concatenate(faces[key].vn)
            if fn.size and fn.max() >= nvn:
                notes.append(f"material {key or '(none)'!r}: normal index {int(fn.max()) + 1} beyond the "
                             f"{nvn} vn lines; its normals are ignored")
                fn = None
        if fv.size and (fv.min() < 0 or fv.max() >= nv):
            raise InputError(f"OBJ file {path}: face index out of range in material {key or '(none)'!r} "
                             f"({int(fv.min()) + 1}..{int(fv.max()) + 1} for {nv} vertices)")
        mat = None
        if key:
            mat = materials.get(key)
            if mat is None:
                raise InputError(f"OBJ file {path}: material {key!r} (usemtl) is not defined in its MTL file(s)")
        has_uv = (ft >= 0).all(axis=1)
        groups = [(has_uv, True), (~has_uv, False)] if has_uv.any() and not has_uv.all() else \
            [(None, bool(has_uv.all()) and len(ft) > 0)]
        for sel, with_uv in groups:
            gv, gt = (fv, ft) if sel is None else (fv[sel], ft[sel])
            gn = None if fn is None else (fn if sel is None else fn[sel])
            if len(gv) == 0:
                continue
            textured = with_uv and mat is not None and mat.texture_path is not None
            name = key or "default"
            if not with_uv and len(groups) == 2:
                name = f"{name}#no-uv"
            if textured:
                if gt.min() < 0 or gt.max() >= nvt:
                    raise InputError(f"OBJ file {path}: texture coordinate index out of range in material "
                                     f"{key!r} ({int(gt.min()) + 1}..{int(gt.max()) + 1} for {nvt} texcoords)")
                # a vertex is a (position, texcoord) pair (+ its normal index)
                uniq, inv = _compact_pairs(gv.reshape(-1), gt.reshape(-1), nvt)
                pn = None
                if gn is not None:
                    ut, inv = _compact_pairs(inv, gn.reshape(-1), nvn)
                    uniq, pn = uniq[ut // nvn], ut % nvn
                pv, pt = uniq // nvt, uniq % nvt
                uv = uvs[pt].astype(np.float64) * np.asarray(mat.uv_scale) + np.asarray(mat.uv_offset)
                tex = tex_cache.get(mat.texture_path)
                if tex is None:
                    tex = tex_cache[mat.texture_path] = TextureImage.from_file(mat.texture_path)  # decoded on demand
                mesh = SceneMesh(name, positions[pv], inv.reshape(-1, 3), uv=uv.astype(np.float32), texture=tex,
                                 base_color=mat.kd)
            elif gn is not None:
                ut, inv = _compact_pairs(gv.reshape(-1), gn.reshape(-1), nvn)
                pv, pn = ut // nvn, ut % nvn
            else:
                pv, inv = _compact(gv.reshape(-1))
                pn = None
            if not textured:
                base = mat.kd if mat is not None else DEFAULT_GREY
                mesh = SceneMesh(name, positions[pv], inv.reshape(-1, 3), base_color=base)
            if pn is not None:
                mesh.vertex_normals = normals[pn].astype(np.float32)
            if colors is not None and mesh.texture is None:
                mesh.vertex_colors = colors_to_u8(colors[pv])
            meshes.append(mesh)
    return meshes
