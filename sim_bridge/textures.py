"""Procedural textures for the simulated Mars scene: regolith, igneous and sedimentary rock.

No Mars imagery ships on PyPI (the packages that offer it fetch it from the network), so every
texture is generated from a seed. All generators are pure functions of ``(seed, size)`` built
on numpy's ``default_rng`` and FFT filtering, so the same seed gives a bit-identical image in
any process.

Looks aimed at (the two classes must be told apart by appearance, not by one memorised image):

- **regolith**: ochre-red dust and sand, multi-scale mottling, sparse pebbles. The noise is
  periodic (FFT synthesis) so the texture tiles seamlessly over the heightfield.
- **igneous** (basalt-like): dark grey, fine-grained, light speckles (phenocrysts) and, on some
  rocks, dark vesicles with a lighter rim; a patchy reddish dust veneer.
- **sedimentary** (sandstone/mudstone-like): lighter buff/tan/red tones in horizontal layers of
  random thickness with wavy boundaries, fine grain on top.

Every rock gets its own ``texture_seed``, which varies tone, hue, speckle and vesicle density,
layer palette, thickness and waviness, so a classifier has to learn the class, not a texture.
Images are (size, size, 3) uint8 RGB; row 0 is texture coordinate v = 0.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

FloatImage = NDArray[np.float64]
RGBImage = NDArray[np.uint8]

REGOLITH_STREAM = 1
IGNEOUS_STREAM = 2
SEDIMENTARY_STREAM = 3


def _rng(seed: int, stream: int) -> np.random.Generator:
    """Independent generator per (seed, texture family)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), 7919, stream]))


def periodic_noise(
    rng: np.random.Generator,
    size: int,
    beta: float,
    min_wavelength_px: float = 1.0,
    max_wavelength_px: float | None = None,
) -> FloatImage:
    """Tileable coloured noise with power spectrum ~ 1/f^beta, zero mean, unit std.

    Args:
        rng: random generator.
        size: image side [px].
        beta: spectral exponent (0 white, 2 brownian-like "clouds").
        min_wavelength_px: shortest wavelength kept [px].
        max_wavelength_px: longest wavelength kept [px] (default: the image side).

    Returns:
        (size, size) float image, periodic in both axes.
    """
    white = rng.standard_normal((size, size))
    spectrum = np.fft.rfft2(white)
    ky = np.fft.fftfreq(size)[:, None]
    kx = np.fft.rfftfreq(size)[None, :]
    k = np.hypot(kx, ky)
    k_hi = 1.0 / max(min_wavelength_px, 1.0)
    k_lo = 1.0 / (max_wavelength_px if max_wavelength_px else size)
    with np.errstate(divide="ignore"):
        filt = np.where((k >= k_lo) & (k <= k_hi), k ** (-beta / 2.0), 0.0)
    field = np.fft.irfft2(spectrum * filt, s=(size, size))
    std = field.std()
    return (field - field.mean()) / (std if std > 0 else 1.0)


def _splat_discs(
    canvas: FloatImage,
    centres: NDArray[np.float64],
    radii: NDArray[np.float64],
    values: NDArray[np.float64],
    wrap: bool,
) -> None:
    """Paint soft discs of per-disc value (N, C) into an (H, W, C) float canvas in place."""
    size = canvas.shape[0]
    for (cx, cy), r, val in zip(centres, radii, values, strict=True):
        ext = int(np.ceil(r + 1.5))
        xs = np.arange(int(cx) - ext, int(cx) + ext + 1)
        ys = np.arange(int(cy) - ext, int(cy) + ext + 1)
        dx = xs[None, :] + 0.5 - cx
        dy = ys[:, None] + 0.5 - cy
        alpha = np.clip(r + 0.5 - np.hypot(dx, dy), 0.0, 1.0)[..., None]
        if wrap:
            xi, yi = xs % size, ys % size
        else:
            okx, oky = (xs >= 0) & (xs < size), (ys >= 0) & (ys < size)
            xi, yi = xs[okx], ys[oky]
            alpha = alpha[np.ix_(oky, okx)]
        patch = canvas[np.ix_(yi, xi)]
        canvas[np.ix_(yi, xi)] = patch * (1.0 - alpha) + alpha * val


def _to_uint8(img: FloatImage) -> RGBImage:
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


def regolith_texture(seed: int, size: int = 1024) -> RGBImage:
    """Tileable Martian regolith: ochre dust and sand, mottling and sparse pebbles.

    Scales are relative to the tile: at the simulator's default 8 m tile a 1024 px texture
    has 0.8 cm texels, about one camera pixel at 1.3 m range.

    Args:
        seed: texture seed.
        size: image side [px].

    Returns:
        (size, size, 3) uint8 RGB image, periodic in both axes.
    """
    rng = _rng(seed, REGOLITH_STREAM)
    px = size / 1024.0  # texels per 0.8 cm
    base = np.array([0.62, 0.45, 0.33]) * rng.uniform(0.95, 1.05, 3)
    clouds = periodic_noise(rng, size, beta=2.2, min_wavelength_px=8.0 * px)
    sand = periodic_noise(rng, size, beta=0.6, min_wavelength_px=1.0)
    tint = periodic_noise(rng, size, beta=2.6, min_wavelength_px=64.0 * px)
    lum = 1.0 + 0.12 * clouds + 0.07 * sand
    img = base[None, None, :] * lum[..., None]
    # Low-frequency hue drift: darker, browner patches vs. brighter dust.
    img[..., 0] += 0.03 * tint
    img[..., 2] -= 0.02 * tint
    n_pebbles = int(size * size / 2500)
    centres = rng.uniform(0, size, (n_pebbles, 2))
    radii = px * rng.uniform(0.7, 4.0, n_pebbles) ** 1.0
    shade = rng.uniform(0.55, 1.15, n_pebbles)[:, None] * base[None, :]
    _splat_discs(img, centres, radii, shade, wrap=True)
    return _to_uint8(img)


def igneous_texture(seed: int, size: int = 256) -> RGBImage:
    """Basalt-like rock: dark, fine-grained, speckled, sometimes vesicular, dusty patches.

    Args:
        seed: per-rock texture seed.
        size: image side [px].

    Returns:
        (size, size, 3) uint8 RGB image.
    """
    rng = _rng(seed, IGNEOUS_STREAM)
    tone = rng.uniform(0.16, 0.30)
    hue = np.array([1.0, 1.0, 1.0]) + rng.uniform(-0.08, 0.08, 3)  # bluish to brownish greys
    grain = periodic_noise(rng, size, beta=0.3, min_wavelength_px=1.0)
    mottle = periodic_noise(rng, size, beta=2.0, min_wavelength_px=6.0)
    lum = tone * (1.0 + rng.uniform(0.10, 0.22) * grain + 0.10 * mottle)
    img = lum[..., None] * hue[None, None, :]

    # Phenocrysts: small light crystals (feldspar, olivine), density varies per rock.
    n_speckles = int(size * size * rng.uniform(0.002, 0.012))
    centres = rng.uniform(0, size, (n_speckles, 2))
    radii = rng.uniform(0.4, 1.3, n_speckles)
    light = rng.uniform(0.45, 0.80, n_speckles)[:, None]
    green = np.array([0.95, 1.0, 0.85])[None, :]
    colours = light * np.where(rng.random(n_speckles)[:, None] < 0.3, green, 1.0)
    _splat_discs(img, centres, radii, colours, wrap=False)

    # Vesicles on about half of the rocks: dark gas-bubble pits with a faint light rim.
    if rng.random() < 0.55:
        n_vesicles = int(size * size * rng.uniform(0.0005, 0.003))
        centres = rng.uniform(0, size, (n_vesicles, 2))
        radii = rng.uniform(1.0, 3.5, n_vesicles)
        rim = np.full((n_vesicles, 3), tone * 1.5)
        _splat_discs(img, centres, radii + 0.8, rim, wrap=False)
        _splat_discs(img, centres, radii, np.full((n_vesicles, 3), tone * 0.35), wrap=False)

    # Patchy reddish dust veneer, as on most Martian rocks.
    dust = np.clip(periodic_noise(rng, size, beta=2.5, min_wavelength_px=8.0) - 0.8, 0, None)
    dust_amount = rng.uniform(0.0, 0.35)
    dust_colour = np.array([0.55, 0.36, 0.24])
    a = np.clip(dust * dust_amount, 0.0, 0.6)[..., None]
    img = img * (1.0 - a) + a * dust_colour[None, None, :]
    return _to_uint8(img)


def sedimentary_texture(seed: int, size: int = 256) -> RGBImage:
    """Sandstone/mudstone-like rock: light tones in wavy horizontal layers of random thickness.

    Layers run along the image rows (texture v), which the rock meshes map to height, so the
    bands appear horizontal on the rock.

    Args:
        seed: per-rock texture seed.
        size: image side [px].

    Returns:
        (size, size, 3) uint8 RGB image.
    """
    rng = _rng(seed, SEDIMENTARY_STREAM)
    palette_base = np.array(
        [
            [0.78, 0.66, 0.50],  # buff sandstone
            [0.72, 0.52, 0.36],  # tan
            [0.66, 0.42, 0.30],  # reddish mudstone
            [0.80, 0.72, 0.60],  # pale grey-buff
            [0.60, 0.46, 0.34],  # brown siltstone
            [0.74, 0.58, 0.40],  # ochre
        ]
    )
    n_colours = int(rng.integers(2, 5))
    palette = palette_base[rng.choice(len(palette_base), n_colours, replace=False)]
    palette = np.clip(palette * rng.uniform(0.9, 1.08), 0.0, 1.0)

    # Layer boundaries in v with exponential thicknesses (thin laminae and thick beds).
    mean_thick = rng.uniform(5.0, 18.0)
    edges = [0.0]
    while edges[-1] < size * 1.3:
        edges.append(edges[-1] + max(1.5, rng.exponential(mean_thick)))
    edges_arr = np.array(edges)
    # Consecutive layers never repeat a palette colour, so the bands always show.
    steps = rng.integers(1, n_colours, len(edges_arr))
    layer_colour = palette[np.cumsum(steps) % n_colours]
    layer_colour *= rng.uniform(0.88, 1.08, (len(edges_arr), 1))

    # Wavy, slightly tilted boundaries: displace v by smooth noise along u.
    v, u = np.mgrid[0:size, 0:size].astype(float)
    wave = periodic_noise(rng, size, beta=3.0, min_wavelength_px=24.0)
    tilt = rng.uniform(-0.08, 0.08)
    v_disp = v + rng.uniform(1.0, 4.0) * wave + tilt * (u - size / 2) + 0.15 * size
    idx = np.clip(np.searchsorted(edges_arr, v_disp) - 1, 0, len(edges_arr) - 1)
    img = layer_colour[idx]

    # Darker partings at the boundaries, then fine sand grain and weathering mottles.
    frac = (v_disp - edges_arr[idx]) / np.maximum(np.diff(np.r_[edges_arr, np.inf])[idx], 1.0)
    parting = np.exp(-((frac * 12.0) ** 2)) * rng.uniform(0.05, 0.18)
    grain = periodic_noise(rng, size, beta=0.4, min_wavelength_px=1.0)
    mottle = periodic_noise(rng, size, beta=2.0, min_wavelength_px=10.0)
    lum = 1.0 - parting + rng.uniform(0.04, 0.08) * grain + 0.05 * mottle
    img = img * lum[..., None]
    return _to_uint8(img)


def rock_texture(kind: str, seed: int, size: int = 256) -> RGBImage:
    """Texture for a rock of class ``kind`` ("igneous" or "sedimentary")."""
    if kind == "igneous":
        return igneous_texture(seed, size)
    if kind == "sedimentary":
        return sedimentary_texture(seed, size)
    raise ValueError(f"unknown rock kind {kind!r}; expected 'igneous' or 'sedimentary'")


def write_png(path: str | os.PathLike[str], rgb: RGBImage) -> Path:
    """Write an RGB uint8 image as PNG atomically (safe when processes share a cache dir)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"PNG encoding failed for {path}")
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".png.tmp")
    with os.fdopen(fd, "wb") as f:
        f.write(buf.tobytes())
    os.replace(tmp, path)
    return path
