"""Deterministic, tileable procedural floor textures and image-texture helpers (numpy only).

Every texture is a float32 (H, W, 3) array of LINEAR reflectance factors with mean ~1 per
channel, to be multiplied by the floor's base colour (``floor.color``). Textures are periodic
(built in the Fourier domain), so they tile without seams when repeated over the floor.

Kinds (scales are physical: the tile covers :data:`TILE_SIZE_M` metres):

- ``carpet``: fine, isotropic fibre noise (mm scale) with weak larger mottling; low contrast.
- ``concrete``: 1/f (fractal) mottling at cm-dm scale plus sparse dark pores.
- ``grass``: blades: noise stretched along one direction, strong contrast, yellow/green hue shifts.
"""

from __future__ import annotations

import numpy as np

from mirrorbench.colour import srgb_eotf
from mirrorbench.errors import InputError

KINDS = ("carpet", "concrete", "grass")
#: Side (m) of one texture tile on the floor.
TILE_SIZE_M = 1.0
#: Default tile resolution (px); 1 m / 512 px ~ 2 mm per texel, below a Tello pixel at >= 1.5 m.
TILE_PX = 512


def _band_noise(rng: np.random.Generator, n: int, f_lo: float, f_hi: float, slope: float = 0.0,
                stretch=(1.0, 1.0)) -> np.ndarray:
    """Periodic zero-mean unit-std noise with spatial frequencies in [f_lo, f_hi] cycles/tile.

    ``slope`` is the power-law exponent of the amplitude spectrum (0 = flat, 1 = 1/f).
    ``stretch`` scales the frequency axes (x, y): stretch > 1 along an axis makes features shorter
    along it.
    """
    fy = np.fft.fftfreq(n)[:, None] * n / stretch[1]
    fx = np.fft.fftfreq(n)[None, :] * n / stretch[0]
    f = np.hypot(fx, fy)
    amp = np.where((f >= f_lo) & (f <= f_hi), 1.0 / np.maximum(f, 1.0) ** slope, 0.0)
    spec = amp * (rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n)))
    img = np.fft.ifft2(spec).real
    s = img.std()
    return img / s if s > 0 else img


def procedural_texture(kind: str, size_px: int = TILE_PX, seed: int = 0) -> np.ndarray:
    """Tileable (size_px, size_px, 3) float32 linear reflectance factors (mean ~1, >= 0.05).

    Same ``kind``, ``size_px`` and ``seed`` give the identical array.
    """
    if kind not in KINDS:
        raise InputError(f"procedural texture must be one of {', '.join(KINDS)}, got {kind!r}")
    n = int(size_px)
    if n < 8:
        raise InputError(f"procedural texture size must be >= 8 px, got {size_px}")
    rng = np.random.default_rng([int(seed), KINDS.index(kind)])
    cyc = lambda period_m: TILE_SIZE_M / period_m  # cycles per tile for a feature period  # noqa: E731
    if kind == "carpet":
        fibres = _band_noise(rng, n, cyc(0.02), n / 2)            # 1 mm .. 2 cm
        mottle = _band_noise(rng, n, cyc(0.5), cyc(0.05), 1.0)     # 5 cm .. 50 cm
        lum = 1.0 + 0.18 * fibres + 0.06 * mottle
        tint = np.stack([lum, lum, lum], -1)
    elif kind == "concrete":
        frac = _band_noise(rng, n, cyc(1.0), n / 2, 1.0)           # fractal mottling
        fine = _band_noise(rng, n, cyc(0.01), n / 2)
        pores = (_band_noise(rng, n, cyc(0.01), n / 2) > 2.6).astype(float)
        lum = 1.0 + 0.12 * frac + 0.05 * fine - 0.5 * pores
        tint = np.stack([lum, lum * 0.99, lum * 0.97], -1)
    else:  # grass
        blades = _band_noise(rng, n, cyc(0.05), n / 2, 0.0, stretch=(1.0, 4.0))
        clumps = _band_noise(rng, n, cyc(0.6), cyc(0.05), 1.0)
        hue = _band_noise(rng, n, cyc(0.8), cyc(0.1), 1.0)
        lum = 1.0 + 0.35 * blades + 0.15 * clumps
        tint = np.stack([lum * (1.0 + 0.25 * hue), lum, lum * (1.0 - 0.1 * hue)], -1)
    tint = np.clip(tint, 0.05, None)
    tint /= tint.reshape(-1, 3).mean(axis=0)
    return tint.astype(np.float32)


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear (IEC 61966-2-1)."""
    x = np.asarray(x, dtype=np.float64)
    return srgb_eotf(x)


def image_to_linear_rgb(image: np.ndarray) -> np.ndarray:
    """uint8 gray (H, W) / RGB (H, W, 3) sRGB image -> float32 (H, W, 3) linear reflectance."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=-1)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise InputError(f"texture image must be HxW or HxWx3, got shape {img.shape}")
    img = img[..., :3]
    if img.dtype == np.uint8:
        return srgb_to_linear(img / 255.0).astype(np.float32)
    return np.clip(img, 0, None).astype(np.float32)


def load_image_texture(path) -> np.ndarray:
    """Read an image file (PNG/JPEG, sRGB) -> float32 (H, W, 3) linear reflectance."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: cannot read the texture image")
    return image_to_linear_rgb(img[..., ::-1].copy())


def floor_texture(kind_or_path: str, base_color, seed: int = 0, base_dir=None) -> np.ndarray | None:
    """The floor's linear reflectance texture: ``base_color`` x the procedural pattern, or the
    image at ``kind_or_path`` as is; ``None`` for ``"none"`` (plain colour)."""
    if kind_or_path == "none":
        return None
    if kind_or_path in KINDS:
        return (procedural_texture(kind_or_path, seed=seed) * np.asarray(base_color, dtype=np.float32)
                ).clip(0.0, 1.0).astype(np.float32)
    from pathlib import Path

    p = Path(kind_or_path)
    if not p.is_absolute() and base_dir is not None and (Path(base_dir) / p).exists():
        p = Path(base_dir) / p
    return load_image_texture(p)
