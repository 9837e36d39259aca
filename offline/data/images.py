"""Reading and writing the images datasets are made of.

Every image is read as float32 RGBA in ``[0, 1]``, shape ``(H, W, 4)``, whatever its file
mode: RGB gets alpha 1, grayscale is repeated into RGB, palette images are expanded
(honouring their transparency), and 16-bit images are scaled by ``1 / 65535`` (8-bit ones
by ``1 / 255``). 16-bit colour PNGs are decoded exactly with ``imagecodecs`` when it is
installed; without it Pillow reduces them to 8 bits first.

Any failure to read a file (missing, not an image, truncated, corrupt) is a
``DatasetError`` naming the file and the problem, so a loader can let it propagate.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from PIL import Image, UnidentifiedImageError

from nerfhub.atomic import atomic_write_bytes
from nerfhub.errors import InputError
from nerfhub.offline.data.dataset import DatasetError
from nerfhub.offline.data.downscale import area_downscale, check_factor, downscaled_size

Float32Array = NDArray[np.float32]

#: Pillow modes holding one 16-bit (or wider integer) channel.
_GRAY16_MODES = frozenset({"I;16", "I;16B", "I;16L", "I;16N", "I"})
#: PNG raw modes Pillow silently reduces to 8 bits.
_PNG16_COLOUR_RAWMODES = frozenset({"RGB;16B", "RGBA;16B", "LA;16B"})


def _open(path: Path) -> Image.Image:
    """``Image.open`` with every failure turned into a ``DatasetError``."""
    try:
        return Image.open(path)
    except FileNotFoundError:
        raise DatasetError(path, "image file not found") from None
    except IsADirectoryError:
        raise DatasetError(path, "expected an image file, found a folder") from None
    except UnidentifiedImageError:
        raise DatasetError(path, "not a readable image (unknown or corrupt format)") from None
    except Exception as exc:  # Pillow's plugins raise many kinds for malformed headers
        raise DatasetError(path, f"cannot open image: {exc}") from exc


def read_image_size(path: Path | str) -> tuple[int, int]:
    """``(width, height)`` of an image file, validated without decoding its pixels.

    Pillow's ``verify`` checks the file's structure where the format allows it (for PNG:
    every chunk and its CRC, so a truncated or corrupt PNG is rejected here as
    ``read_image`` would reject it); for JPEG only the header is checked.
    """
    path = Path(path)
    with _open(path) as im:
        size = (int(im.size[0]), int(im.size[1]))
        try:
            im.verify()
        except Exception as exc:  # OSError, SyntaxError, struct/zlib errors, ...
            raise DatasetError(path, f"corrupt or truncated image: {exc}") from exc
    if size[0] <= 0 or size[1] <= 0:
        raise DatasetError(path, f"image has an empty size {size[0]}x{size[1]}")
    return size


def _png16_colour(path: Path) -> Float32Array | None:
    """Exact decode of a 16-bit colour PNG with imagecodecs, or None if not installed."""
    try:
        import imagecodecs
    except ImportError:  # pragma: no cover - imagecodecs is part of the offline extra
        return None
    try:
        raw = np.asarray(imagecodecs.png_decode(path.read_bytes()))
    except Exception as exc:  # imagecodecs raises its own error classes
        raise DatasetError(path, f"corrupt 16-bit PNG: {exc}") from exc
    if raw.ndim != 3 or raw.shape[2] not in (2, 3, 4):
        raise DatasetError(path, f"unexpected 16-bit PNG layout {raw.shape}")
    values = raw.astype(np.float32) / np.float32(65535.0)
    if raw.shape[2] == 2:  # gray + alpha
        values = np.concatenate([np.repeat(values[..., :1], 3, axis=2), values[..., 1:]], 2)
    return _with_alpha(values)


def _with_alpha(values: Float32Array) -> Float32Array:
    """Gray (H, W), RGB (H, W, 3) or RGBA (H, W, 4) float values as RGBA."""
    if values.ndim == 2:
        values = np.repeat(values[..., None], 3, axis=2)
    if values.shape[2] == 3:
        ones = np.ones((*values.shape[:2], 1), dtype=np.float32)
        values = np.concatenate([values, ones], axis=2)
    return np.ascontiguousarray(values, dtype=np.float32)


def _decode(path: Path, im: Image.Image) -> Float32Array:
    mode = im.mode
    rawmodes = {getattr(t, "args", None) for t in getattr(im, "tile", ())}
    if im.format == "PNG" and rawmodes & _PNG16_COLOUR_RAWMODES:
        exact = _png16_colour(path)
        if exact is not None:
            return exact
    im.load()
    if mode in _GRAY16_MODES:
        gray = np.asarray(im).astype(np.float32) / np.float32(65535.0)
        return _with_alpha(np.clip(gray, 0.0, 1.0))
    if mode == "F":
        return _with_alpha(np.clip(np.asarray(im, dtype=np.float32), 0.0, 1.0))
    if mode != "RGBA":
        try:
            im = im.convert("RGBA")
        except ValueError as exc:
            raise DatasetError(path, f"unsupported image mode {mode!r}: {exc}") from exc
    rgba = np.asarray(im, dtype=np.uint8)
    return rgba.astype(np.float32) / np.float32(255.0)


def read_image(path: Path | str) -> Float32Array:
    """Decode an image file to float32 RGBA in ``[0, 1]``, shape ``(H, W, 4)``."""
    path = Path(path)
    with _open(path) as im:
        try:
            out = _decode(path, im)
        except DatasetError:
            raise
        except Exception as exc:  # OSError, SyntaxError, struct/zlib errors, ...
            raise DatasetError(path, f"corrupt or truncated image: {exc}") from exc
    if out.shape[0] == 0 or out.shape[1] == 0:
        raise DatasetError(path, f"image has an empty size {out.shape[1]}x{out.shape[0]}")
    return out


def composite_on_white(rgba: NDArray[np.floating]) -> tuple[Float32Array, Float32Array]:
    """Straight-alpha RGBA ``(..., 4)`` over white: ``rgb * a + (1 - a)``, and ``a``.

    An RGB array ``(..., 3)`` is returned as is with alpha 1. Returns float32 ``rgb``
    of shape ``(..., 3)`` and ``alpha`` of shape ``(...)``.
    """
    arr = np.asarray(rgba, dtype=np.float32)
    if arr.ndim < 1 or arr.shape[-1] not in (3, 4):
        raise InputError(f"expected an RGB or RGBA array (..., 3|4), got shape {arr.shape}")
    if arr.shape[-1] == 3:
        return arr.copy(), np.ones(arr.shape[:-1], dtype=np.float32)
    alpha = arr[..., 3]
    rgb = arr[..., :3] * alpha[..., None] + (np.float32(1.0) - alpha[..., None])
    return rgb.astype(np.float32, copy=False), np.ascontiguousarray(alpha)


def to_uint8(values: NDArray[np.generic]) -> NDArray[np.uint8]:
    """Float values in ``[0, 1]`` to uint8 by ``round(clip(x, 0, 1) * 255)``; uint8 kept."""
    arr = np.asarray(values)
    if arr.dtype == np.uint8:
        return arr
    if not np.issubdtype(arr.dtype, np.floating):
        raise InputError(f"image values must be float or uint8, got dtype {arr.dtype}")
    if not np.all(np.isfinite(arr)):
        raise InputError("image values contain NaN or infinite values")
    return np.round(np.clip(arr, 0.0, 1.0) * 255.0).astype(np.uint8)


def encode_png(image: NDArray[np.generic]) -> bytes:
    """PNG bytes for a gray ``(H, W)``, RGB ``(H, W, 3)`` or RGBA ``(H, W, 4)`` image.

    The PNG writer of every image but a variant's feature textures, which are encoded with
    the CF/CS/PNG-CL knobs by ``nerfhub.offline.encode.encoders.encode_feature_png``."""
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] in (3, 4))):
        raise InputError(f"expected an (H, W), (H, W, 3) or (H, W, 4) image, got {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise InputError(f"cannot write an empty image of shape {arr.shape}")
    data = np.ascontiguousarray(to_uint8(arr))
    buf = io.BytesIO()
    Image.fromarray(data).save(buf, format="PNG")
    return buf.getvalue()


def write_png(path: Path | str, image: NDArray[np.generic]) -> None:
    """Write an image as PNG, atomically (encoded in memory, then temp file + rename).

    Float values are mapped to uint8 by ``round(clip(x, 0, 1) * 255)``; uint8 is written
    as is. Gray, RGB and RGBA arrays are accepted.
    """
    path = Path(path)
    try:
        data = encode_png(image)
    except InputError as exc:
        raise InputError(f"{path}: {exc.message}") from exc
    atomic_write_bytes(path, data)


def _usable_cpus() -> int:
    """CPUs this process may run on (affinity-aware where the platform tells)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def size_mismatch(
    path: Path, got: tuple[int, int], size: tuple[int, int], reference: str
) -> DatasetError:
    """The error for an image whose size differs from the dataset's (both sizes named)."""
    return DatasetError(
        path,
        f"image is {got[0]}x{got[1]} but {reference} is {size[0]}x{size[1]}; "
        "all images of a dataset must share one resolution",
    )


def check_image_sizes(paths: Sequence[Path], size: tuple[int, int], reference: str) -> None:
    """Validate every file's header (no pixel decoding) and that all have ``size``."""
    for path in paths:
        got = read_image_size(path)
        if got != size:
            raise size_mismatch(path, got, size, reference)


def read_composited(path: Path | str, factor: int = 1) -> tuple[Float32Array, Float32Array]:
    """Read an image, composite it on white, then area-downscale colour and alpha.

    Returns float32 ``rgb (h, w, 3)`` and ``alpha (h, w)``.
    """
    rgb, alpha = composite_on_white(read_image(path))
    return area_downscale(rgb, factor), area_downscale(alpha, factor)


def read_composited_stack(
    paths: Sequence[Path],
    size: tuple[int, int],
    factor: int = 1,
    *,
    reference: str,
    workers: int | None = None,
) -> tuple[Float32Array, Float32Array]:
    """Decode many same-sized images into ``rgb (N, h, w, 3)`` and ``alpha (N, h, w)``.

    ``size`` is the ``(width, height)`` every file must have (``reference`` names the
    file it came from, for the error message); a file of another size is a
    ``DatasetError`` naming both sizes. Images are decoded on a few threads (Pillow
    releases the GIL while decoding) straight into preallocated arrays.
    """
    factor = check_factor(factor)
    width, height = size
    w, h = downscaled_size(width, height, factor)
    rgb = np.empty((len(paths), h, w, 3), dtype=np.float32)
    alpha = np.empty((len(paths), h, w), dtype=np.float32)

    def load(i: int) -> None:
        rgba = read_image(paths[i])
        got = (rgba.shape[1], rgba.shape[0])
        if got != (width, height):
            raise size_mismatch(paths[i], got, size, reference)
        colour, a = composite_on_white(rgba)
        rgb[i] = area_downscale(colour, factor)
        alpha[i] = area_downscale(a, factor)

    n_workers = workers if workers is not None else min(8, _usable_cpus())
    if n_workers <= 1 or len(paths) <= 1:
        for i in range(len(paths)):
            load(i)
    else:
        pool = ThreadPoolExecutor(max_workers=n_workers)
        try:
            for _ in pool.map(load, range(len(paths))):
                pass
        finally:  # on the first failure, drop the decodes not yet started
            pool.shutdown(wait=True, cancel_futures=True)
    return rgb, alpha
