"""Procedural, seamlessly tiling textures for the built-in ``demo`` scenes, and texture sampling.

Every generator takes a ``numpy.random.Generator`` and a size and returns an ``[size, size, 3]``
uint8 sRGB image, row 0 at the top (the ``SceneMesh.texture`` convention). All patterns are periodic
over the image, so they tile without seams under the *repeat* wrap mode that ``SceneMesh`` uv
coordinates rely on (uv outside [0, 1] repeat). Their fine detail is what gives stereo matching and
monocular networks something to hold on to; flat colours would not.

``sample_texture`` is the one place that defines how a ``(u, v)`` coordinate (v up) maps to a texel
(row 0 at the top); the export and the tests use it, and it documents what the renderers implement.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

TextureFn = Callable[[np.random.Generator, int], np.ndarray]


# ----------------------------------------------------------------------------------------------
# Building blocks
# ----------------------------------------------------------------------------------------------

def periodic_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """[size, size] float32 value noise in [0, 1] on a ``cells`` x ``cells`` periodic lattice.

    Smoothstep interpolation between lattice values; the lattice wraps, so the result tiles.
    ``size`` must be a multiple of ``cells``.
    """
    lattice = rng.random((cells, cells), dtype=np.float32)
    t = (np.arange(size, dtype=np.float32) + 0.5) * (cells / size) - 0.5
    i0 = np.floor(t).astype(np.int64)
    f = t - i0
    f = f * f * (3.0 - 2.0 * f)
    i0 %= cells
    i1 = (i0 + 1) % cells
    # separable: interpolate along x (columns), then along y (rows); plain gathers, no BLAS
    # (BLAS threads contend badly on a busy machine)
    cols = lattice[:, i0] * (1.0 - f) + lattice[:, i1] * f  # [cells, size]
    return (cols[i0] * (1.0 - f)[:, None] + cols[i1] * f[:, None]).astype(np.float32)


def fractal_noise(rng: np.random.Generator, size: int, base_cells: int = 4,
                  octaves: int = 5, persistence: float = 0.55) -> np.ndarray:
    """[size, size] float32 multi-octave periodic value noise normalised to [0, 1]."""
    out = np.zeros((size, size), np.float32)
    amp, total, cells = 1.0, 0.0, base_cells
    for _ in range(octaves):
        if cells > size:
            break
        out += amp * periodic_noise(rng, size, cells)
        total += amp
        amp *= persistence
        cells *= 2
    out /= total
    lo, hi = float(out.min()), float(out.max())
    return (out - lo) / max(hi - lo, 1e-6)


def random_color(rng: np.random.Generator, sat: tuple[float, float] = (0.2, 0.8),
                 val: tuple[float, float] = (0.35, 0.95)) -> np.ndarray:
    """A random sRGB colour as float32 [3] in [0, 1] (sampled in HSV)."""
    h = rng.random()
    s = rng.uniform(*sat)
    v = rng.uniform(*val)
    k = (np.array([5.0, 3.0, 1.0]) + h * 6.0) % 6.0
    rgb = v - v * s * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return rgb.astype(np.float32)


def _mix(c0: np.ndarray, c1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Blend two colours by a [h, w] weight map: [h, w, 3] float."""
    return c0[None, None, :] * (1.0 - t[..., None]) + c1[None, None, :] * t[..., None]


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


def _grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel-centre coordinates x (columns) and y (rows) in [0, 1)."""
    t = (np.arange(size, dtype=np.float32) + 0.5) / size
    return np.meshgrid(t, t, indexing="xy")


# ----------------------------------------------------------------------------------------------
# Texture generators (all periodic over the tile)
# ----------------------------------------------------------------------------------------------

def plaster(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Painted plaster: a base colour with low-contrast multi-scale blotches and speckle."""
    base = random_color(rng, sat=(0.05, 0.45), val=(0.55, 0.95))
    n = fractal_noise(rng, size, base_cells=4, octaves=6)
    speck = periodic_noise(rng, size, min(size, 64))
    shade = 0.78 + 0.3 * n + 0.08 * (speck - 0.5)
    return _to_u8(base[None, None, :] * shade[..., None])


def bricks(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Running-bond bricks with mortar and per-brick colour variation."""
    rows = int(rng.choice([4, 8]))
    cols = rows // 2 if rng.random() < 0.5 else rows // 4 * 2 or 2
    x, y = _grid(size)
    r = np.floor(y * rows).astype(np.int64)
    xs = x * cols + 0.5 * (r % 2)
    c = np.floor(xs).astype(np.int64) % cols
    fx = xs - np.floor(xs)
    fy = y * rows - r
    mortar_w = rng.uniform(0.04, 0.09)
    mortar = (fx < mortar_w * rows / cols) | (fy < mortar_w)
    brick_col = random_color(rng, sat=(0.3, 0.7), val=(0.35, 0.7))
    mortar_col = random_color(rng, sat=(0.0, 0.15), val=(0.6, 0.85))
    per = rng.uniform(0.75, 1.15, size=(rows, cols)).astype(np.float32)
    n = fractal_noise(rng, size, base_cells=8, octaves=4)
    img = brick_col[None, None, :] * (per[r % rows, c] * (0.85 + 0.3 * n))[..., None]
    img[mortar] = mortar_col * (0.9 + 0.2 * n[mortar, None])
    return _to_u8(img)


def planks(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Wooden floor planks: grain along x, staggered joints, per-plank tone."""
    n_planks = int(rng.choice([4, 8]))
    x, y = _grid(size)
    p = np.floor(y * n_planks).astype(np.int64)
    offset = rng.random(n_planks).astype(np.float32)
    xs = (x + offset[p]) % 1.0
    joint = (xs < 0.012) | ((y * n_planks - p) < 0.04)
    grain_noise = fractal_noise(rng, size, base_cells=4, octaves=5)
    grain = 0.5 + 0.5 * np.sin(2 * np.pi * (y * n_planks * 6 + 3.0 * grain_noise))
    c0 = random_color(rng, sat=(0.4, 0.75), val=(0.3, 0.55))
    c1 = c0 * rng.uniform(1.3, 1.7)
    tone = rng.uniform(0.8, 1.15, size=n_planks).astype(np.float32)
    img = _mix(c0, np.clip(c1, 0, 1), grain) * tone[p][..., None]
    img[joint] *= 0.45
    return _to_u8(img)


def tiles(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Square floor/wall tiles with grout; optionally two alternating colours (checker)."""
    n = int(rng.choice([2, 4, 8]))
    x, y = _grid(size)
    ix = np.floor(x * n).astype(np.int64)
    iy = np.floor(y * n).astype(np.int64)
    fx, fy = x * n - ix, y * n - iy
    g = rng.uniform(0.03, 0.07)
    grout = (fx < g) | (fy < g)
    c0 = random_color(rng)
    c1 = random_color(rng) if rng.random() < 0.5 else c0 * 0.8
    chk = ((ix + iy) % 2).astype(np.float32)
    noise = fractal_noise(rng, size, base_cells=8, octaves=4)
    img = _mix(c0, c1, chk) * (0.85 + 0.3 * noise)[..., None]
    img[grout] = random_color(rng, sat=(0, 0.2), val=(0.3, 0.8))
    return _to_u8(img)


def stripes(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Wallpaper stripes of random widths and colours with a faint noise overlay."""
    n = int(rng.choice([4, 8, 16]))
    x, _ = _grid(size)
    k = np.floor(x * n).astype(np.int64)
    palette = np.stack([random_color(rng) for _ in range(3)])
    pattern = rng.integers(0, 3, size=n)
    noise = fractal_noise(rng, size, base_cells=8, octaves=5)
    img = palette[pattern[k]] * (0.85 + 0.3 * noise)[..., None]
    return _to_u8(img)


def dots(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Polka dots on a noisy background (periodic lattice of discs)."""
    n = int(rng.choice([4, 8]))
    x, y = _grid(size)
    fx = x * n % 1.0 - 0.5
    fy = (y * n + 0.5 * (np.floor(x * n) % 2)) % 1.0 - 0.5
    rad = rng.uniform(0.15, 0.35)
    disc = (fx * fx + fy * fy) < rad * rad
    bg, fg = random_color(rng), random_color(rng)
    noise = fractal_noise(rng, size, base_cells=4, octaves=5)
    img = np.broadcast_to(bg, (size, size, 3)) * (0.8 + 0.4 * noise)[..., None]
    img = np.where(disc[..., None], fg * (0.9 + 0.2 * noise)[..., None], img)
    return _to_u8(img)


def marble(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Veined stone: a sine of distorted coordinates (turbulence), periodic."""
    x, y = _grid(size)
    turb = fractal_noise(rng, size, base_cells=4, octaves=6)
    k = int(rng.integers(1, 4))
    v = np.abs(np.sin(np.pi * (k * (x + y) + 4.0 * turb)))
    c0 = random_color(rng, sat=(0.0, 0.3), val=(0.7, 0.95))
    c1 = random_color(rng, sat=(0.1, 0.6), val=(0.2, 0.5))
    return _to_u8(_mix(c1, c0, v ** 0.35))


def fabric(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Woven fabric: fine crossed threads, a tartan-like colour banding and noise."""
    x, y = _grid(size)
    f = int(rng.choice([32, 64]))
    weave = 0.5 + 0.25 * np.sin(2 * np.pi * f * x) * np.sin(2 * np.pi * f * y)
    bands = int(rng.choice([2, 4]))
    band = ((np.floor(x * bands * 2) + np.floor(y * bands * 2)) % 3) / 2.0
    c0, c1 = random_color(rng), random_color(rng)
    noise = fractal_noise(rng, size, base_cells=8, octaves=4)
    img = _mix(c0, c1, band.astype(np.float32) * 0.6) * (weave + 0.3 * noise)[..., None]
    return _to_u8(img)


def metal(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Brushed metal: anisotropic streaks along x with rust/dirt blotches."""
    base = random_color(rng, sat=(0.0, 0.25), val=(0.45, 0.85))
    # streaks: per-row random brightness, smoothed over a few rows with wrap-around (tiles)
    rows = rng.random(size).astype(np.float32)
    rows = np.convolve(np.concatenate([rows[-4:], rows, rows[:4]]), np.ones(9) / 9, "valid")
    streak = np.broadcast_to(rows[:, None].astype(np.float32), (size, size))
    dirt = fractal_noise(rng, size, base_cells=4, octaves=5)
    shade = 0.8 + 0.25 * streak + 0.25 * (dirt - 0.5)
    return _to_u8(base[None, None, :] * shade[..., None])


def checker(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A two-colour checkerboard with noise (strong, unambiguous stereo texture)."""
    n = int(rng.choice([2, 4, 8]))
    x, y = _grid(size)
    chk = ((np.floor(x * n) + np.floor(y * n)) % 2).astype(np.float32)
    c0, c1 = random_color(rng), random_color(rng)
    noise = fractal_noise(rng, size, base_cells=8, octaves=5)
    return _to_u8(_mix(c0, c1, chk) * (0.8 + 0.4 * noise)[..., None])


#: Texture families by surface role (the demo generator picks one per material).
FAMILIES: dict[str, tuple[TextureFn, ...]] = {
    "wall": (plaster, bricks, stripes, dots, tiles, marble),
    "floor": (planks, tiles, marble, fabric, checker),
    "ceiling": (plaster, tiles, marble),
    "furniture": (planks, fabric, metal, marble, checker, dots, stripes, plaster),
}


# ----------------------------------------------------------------------------------------------
# Sampling (the texel convention of SceneMesh)
# ----------------------------------------------------------------------------------------------

def sample_texture(texture: np.ndarray, uv: np.ndarray, mode: str = "bilinear") -> np.ndarray:
    """Colours of ``texture`` at texture coordinates ``uv``, with repeat wrapping.

    texture: [h, w, 3] (or [h, w, C]) image, row 0 at the top.
    uv: [..., 2] with u to the right and v *up* (glTF/OBJ style; (0, 0) = bottom-left corner of
        the image, (1, 1) = top-right). Texel (row r, column c) covers u in [c/w, (c+1)/w) and
        v in [1 - (r+1)/h, 1 - r/h); its centre is at u = (c + 0.5)/w, v = 1 - (r + 0.5)/h.
    mode: ``"bilinear"`` (between texel centres, wrapping across the edges) or ``"nearest"``.
    Returns [..., C] float32 in the texture's units (0..255 for uint8 textures).
    """
    tex = np.asarray(texture)
    h, w = tex.shape[:2]
    uv = np.asarray(uv, dtype=np.float64)
    x = uv[..., 0] * w - 0.5  # continuous column, texel centres at integers
    y = (1.0 - uv[..., 1]) * h - 0.5  # continuous row
    if mode == "nearest":
        c = np.floor(x + 0.5).astype(np.int64) % w
        r = np.floor(y + 0.5).astype(np.int64) % h
        return tex[r, c].astype(np.float32)
    if mode != "bilinear":
        raise ValueError(f"sample_texture: unknown mode {mode!r} (use 'bilinear' or 'nearest')")
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    c0 = x0.astype(np.int64) % w
    r0 = y0.astype(np.int64) % h
    c1 = (c0 + 1) % w
    r1 = (r0 + 1) % h
    t = tex.astype(np.float32)
    top = t[r0, c0] * (1 - fx) + t[r0, c1] * fx
    bot = t[r1, c0] * (1 - fx) + t[r1, c1] * fx
    return (top * (1 - fy) + bot * fy).astype(np.float32)
