"""Integer downscaling of images and cameras by exact area (box) averaging.

Each output pixel is the mean of a ``factor × factor`` block of input pixels, computed in
float64 and returned as float32. When the height or width is not divisible by the factor,
the remainder rows/columns are **cropped at the bottom/right** before averaging. Cropping
there leaves the top-left corner where it was, so output pixel ``(i, j)`` covers input
``[f·i, f·(i+1)) × [f·j, f·(j+1))`` exactly and a point at input pixel coordinate ``x``
lands at ``x / f``: dividing ``fx, fy, cx, cy`` by the factor stays exactly right, while
the size becomes ``W // f × H // f`` (``downscale_camera``).

Colour is averaged *after* compositing on white, and alpha separately. Because
compositing is linear in the colour, the mean of composited colours equals compositing
the premultiplied mean, so a downscaled RGBA image composited on white is exactly the
downscaled composited image; loaders therefore composite first and downscale second.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera


def check_factor(factor: object) -> int:
    """``factor`` as an int >= 1, or an ``InputError``."""
    if isinstance(factor, bool) or not isinstance(factor, (int, np.integer)) or factor < 1:
        raise InputError(f"downscale factor must be an integer >= 1, got {factor!r}")
    return int(factor)


def downscaled_size(width: int, height: int, factor: int) -> tuple[int, int]:
    """``(width // factor, height // factor)``, or an ``InputError`` if that is empty."""
    factor = check_factor(factor)
    w, h = width // factor, height // factor
    if w < 1 or h < 1:
        raise InputError(f"cannot downscale a {width}x{height} image by {factor}")
    return w, h


def area_downscale(array: ArrayLike, factor: int) -> NDArray[np.float32]:
    """Box-average ``(H, W)``, ``(H, W, C)`` or ``(N, H, W, C)`` by an integer factor.

    Values are averaged as they are (uint8 input gives means in 0..255). Factor 1 returns
    the input converted to float32 and otherwise unchanged.
    """
    factor = check_factor(factor)
    arr = np.asarray(array)
    if arr.ndim not in (2, 3, 4):
        raise InputError(f"expected (H, W), (H, W, C) or (N, H, W, C), got shape {arr.shape}")
    if factor == 1:
        return np.asarray(arr, dtype=np.float32)
    squeeze = arr.ndim == 2
    batched = arr.ndim == 4
    if squeeze:
        arr = arr[..., None]
    if not batched:
        arr = arr[None]
    n, height, width, c = arr.shape
    w, h = downscaled_size(width, height, factor)
    blocks = arr[:, : h * factor, : w * factor].reshape(n, h, factor, w, factor, c)
    out = blocks.mean(axis=(2, 4), dtype=np.float64).astype(np.float32)
    if not batched:
        out = out[0]
    if squeeze:
        out = out[..., 0]
    return out


def downscale_camera(camera: Camera, factor: int) -> Camera:
    """The camera of an image area-downscaled by ``factor`` (remainder cropped).

    Size ``W // f × H // f``; ``fx, fy, cx, cy`` divided by ``f`` (see the module
    docstring for why that is exact even when the size is not divisible).
    """
    factor = check_factor(factor)
    if factor == 1:
        return camera
    w, h = downscaled_size(camera.width, camera.height, factor)
    return Camera(
        width=w,
        height=h,
        fx=camera.fx / factor,
        fy=camera.fy / factor,
        cx=camera.cx / factor,
        cy=camera.cy / factor,
        c2w=camera.c2w,
    )
