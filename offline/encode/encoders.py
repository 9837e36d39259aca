"""Variant encoders: the knobs of paper §3.2.2 (Table 1) and the bytes they produce.

A variant is one representation encoded with the knob tuple ``Knobs``
(:mod:`nerfhub.cache.knobs`, their one home: names, ranges, the variant id):

- ``width``: hidden width of the MLP (paper §3.1.1); the variant ships
  ``rep.mlp.for_variant(width, bd)``, the SMF fine-tuned copy where one exists (§3.1.2).
- ``bd`` (1-8): bit depth; every feature byte keeps its top ``bd`` bits (§3.1.2, Fig. 6).
- ``cf`` (0-10): PNG row filter, ``PNG_FILTERS[cf]``: 0-4 one fixed filter for every row,
  5-9 libpng's per-row heuristic over a subset of filters, 10 all five (libpng's default).
- ``cs`` (0-4): zlib strategy (default, filtered, huffman-only, RLE, fixed).
- ``png_cl`` (0-9): zlib compression level.
- ``qp`` (6-14), ``qt`` (10-14): Draco quantization bits of positions and of texture
  coordinates: ``2^q − 1`` steps across the largest extent of the attribute. Beyond the
  paper, ``qt = 0``: no texture coordinates at all, the decoder's k-th triangle takes patch
  slot k (texel k with one texel per triangle) and the atlas is written in that order
  (``offline/encode/layout.py``, docs/formats.md "Implicit texel addressing"); the textures
  then depend on Draco's coder too (``texture_key``).
- ``draco_cl`` (0-6): Draco compression level (speed = 10 − level).

What a client decodes depends only on ``(width, bd, qp, qt)`` (``quality_key``): PNG
is lossless, so CF, CS and PNG-CL change the size and the encode time, never the pixels;
Draco's level picks the connectivity and prediction coding, but every level decodes to
the same quantized triangles (``tests/offline/encode/test_encoders.py`` checks both). Profiling
renders once per quality key (``decoded_representation``) and only sizes the rest.

Roles and media types: ``nerfhub.cache.schema.MEDIA_TYPES``; formats in docs/formats.md
"Variant encoding".
"""

from __future__ import annotations

import dataclasses
import io
import json
from collections.abc import Sequence
from typing import Any

import DracoPy
import imagecodecs
import numpy as np
from numpy.typing import NDArray
from PIL import Image, UnidentifiedImageError

from nerfhub.cache.knobs import IMPLICIT_QT, Knobs, check_knob
from nerfhub.errors import InputError
from nerfhub.offline.encode.layout import (
    client_geometry,
    coder,
    draco_match,
    draco_mesh,
    encode_positions,
    implicit_atlas,
    implicit_coders,
    implicit_mesh,
    quantized_original,
    remapped_atlas,
)
from nerfhub.offline.scene.atlas import FeatureAtlas, truncate_bits
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.mlp import MLPWeights
from nerfhub.offline.scene.representation import Representation

U8 = NDArray[np.uint8]


def atlas_layout(knobs: Knobs) -> int:
    """The atlas order: -1 the trained one (explicit UVs), else Draco's coder's."""
    return coder(knobs.draco_cl) if knobs.implicit else -1


def texture_key(knobs: Knobs) -> tuple[int, int, int, int, int]:
    """What determines the feat0/feat1 blobs: (bd, cf, cs, png_cl, layout)."""
    return (knobs.bd, knobs.cf, knobs.cs, knobs.png_cl, atlas_layout(knobs))


def geometry_key(knobs: Knobs) -> tuple[int, int, int]:
    """What determines the geometry blob: (qp, qt, draco_cl)."""
    return (knobs.qp, knobs.qt, knobs.draco_cl)


def quality_key(knobs: Knobs) -> tuple[int, int, int, int]:
    """What changes the decoded pixels: (width, bd, qp, qt); see the module docstring."""
    return (knobs.width, knobs.bd, knobs.qp, knobs.qt)


def check_width(knobs: Knobs, widths: Sequence[int]) -> None:
    if knobs.width not in widths:
        raise InputError(
            f"variant {knobs.id} has width {knobs.width}, not one of this model's widths "
            f"{tuple(widths)}; pick one of those"
        )


# -- feature textures: PNG through libpng -----------------------------------------------
_F = imagecodecs.PNG.FILTER  # libpng's PNG_FILTER_* bits (png.h): NONE=8 ... PAETH=128
_NONE, _SUB, _UP, _AVG, _PAETH = (int(f) for f in (_F.NONE, _F.SUB, _F.UP, _F.AVG, _F.PAETH))

#: CF → (name, libpng filter bitmask). One bit: that filter on every row. Several bits:
#: libpng picks per row the one with the smallest sum of absolute filtered bytes.
PNG_FILTERS: tuple[tuple[str, int], ...] = (
    ("none", _NONE),
    ("sub", _SUB),
    ("up", _UP),
    ("average", _AVG),
    ("paeth", _PAETH),
    ("none|sub", _NONE | _SUB),
    ("sub|up", _SUB | _UP),
    ("up|paeth", _UP | _PAETH),
    ("none|sub|up", _NONE | _SUB | _UP),  # libpng's PNG_FAST_FILTERS
    ("sub|up|average|paeth", _SUB | _UP | _AVG | _PAETH),
    ("all", _NONE | _SUB | _UP | _AVG | _PAETH),  # libpng's default (PNG_ALL_FILTERS)
)
#: CS → zlib strategy (Z_DEFAULT_STRATEGY = 0 ... Z_FIXED = 4)
ZLIB_STRATEGIES = ("default", "filtered", "huffman-only", "rle", "fixed")

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def encode_feature_png(rgba: U8, cf: int, cs: int, level: int) -> bytes:
    """A standard RGBA8 PNG of ``rgba`` (H, W, 4) uint8 via libpng: row filter
    ``PNG_FILTERS[cf]``, zlib strategy ``cs``, zlib level ``level``. Lossless at every
    setting; no palette or bit-depth reduction.

    Images that are not feature textures (datasets, renders) go through
    :func:`nerfhub.offline.data.images.encode_png` (Pillow); this one exists because the
    CF and CS knobs need libpng's filter sets and zlib strategies, which Pillow does not
    expose, and a published texture's bytes (its blob name) are libpng's."""
    cf, cs, level = check_knob("cf", cf), check_knob("cs", cs), check_knob("png_cl", level)
    a = np.asarray(rgba)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 4 or 0 in a.shape:
        raise InputError(
            f"PNG input must be a non-empty (H, W, 4) uint8 image, got {a.dtype} {a.shape}"
        )
    return bytes(
        imagecodecs.png_encode(
            np.ascontiguousarray(a), level=level, strategy=cs, filter=PNG_FILTERS[cf][1]
        )
    )


def decode_png(data: bytes) -> U8:
    """The (H, W, 4) uint8 pixels of an 8-bit RGBA PNG, decoded by Pillow (not libpng's
    encoder side), as a browser would."""
    # PNG spec §11.2.2: IHDR first; byte 24 = bit depth, byte 25 = colour type (6 = RGBA)
    if len(data) < 33 or data[:8] != _PNG_SIGNATURE or data[12:16] != b"IHDR":
        raise InputError("not a PNG file (bad signature or no IHDR chunk)")
    if data[24] != 8 or data[25] != 6:
        raise InputError(
            f"expected an 8-bit RGBA PNG (bit depth 8, colour type 6), got bit depth "
            f"{data[24]}, colour type {data[25]}; re-encode it with encode_feature_png"
        )
    try:
        with Image.open(io.BytesIO(data), formats=["PNG"]) as im:
            pixels = np.array(im, dtype=np.uint8)
    except (
        UnidentifiedImageError,
        Image.DecompressionBombError,
        OSError,
        SyntaxError,
        ValueError,
    ) as exc:
        raise InputError(f"unreadable PNG ({exc})") from exc
    if pixels.ndim != 3 or pixels.shape[2] != 4:
        raise InputError(f"PNG decoded to {pixels.shape}, expected (H, W, 4)")
    return pixels


def at_bits(atlas: FeatureAtlas, bd: int) -> FeatureAtlas:
    """The atlas truncated to its top ``bd`` bits (itself at 8)."""
    return atlas if check_knob("bd", bd) == 8 else truncate_bits(atlas, bd)


def encode_textures(
    atlas: FeatureAtlas, bd: int, cf: int, cs: int, level: int
) -> tuple[bytes, bytes]:
    """(feat0.png, feat1.png) of the atlas truncated to ``bd`` bits (paper §3.1.2)."""
    a = at_bits(atlas, bd)
    return encode_feature_png(a.feat0, cf, cs, level), encode_feature_png(a.feat1, cf, cs, level)


def layout_atlas(rep: Representation, layout: int, geometry: bytes | None = None) -> FeatureAtlas:
    """The atlas in the order the variant's decoder samples it: the trained one for
    ``layout`` -1 (explicit UVs), else Draco's order for that coder (``geometry``: the
    published bytes, whose order is checked)."""
    if layout < 0:
        return rep.atlas
    if layout not in implicit_coders(rep.patch):
        raise InputError(
            f"implicit texel addressing (qt 0) of {rep.patch}×{rep.patch}-texel patches uses "
            "Draco's edgebreaker coder (draco_cl 1-6), not the sequential one (draco_cl 0)"
        )
    order, turn = draco_match(rep.mesh, layout, geometry)
    return implicit_atlas(rep.atlas, rep.mesh, order, rep.patch, turn)


# -- geometry: Draco --------------------------------------------------------------------
def same_bytes_level(qt: int, level: int) -> int:
    """The lowest Draco level that writes the same bytes as ``level`` for any mesh at
    texture-coordinate bits ``qt``: sizes need only one of them encoded.

    DracoPy sets Draco's encoding speed to 10 − level, and Draco's encoder reads the speed
    only through thresholds: prediction (speed ≥ 10 difference, ≥ 8 difference, ≥ 2
    parallelogram), the symbol coder's level 10 − speed (< 4, < 6, > 7, > 9), the
    edgebreaker variant (standard at speed ≥ 5, valence below), one connectivity for all
    attributes (speed ≥ 6) and the prediction-degree traversal (speed 0). Levels 1 and 2
    (speeds 9, 8) fall on the same side of every one; with positions alone (``qt`` 0: no
    second attribute, so the connectivity threshold does not apply) so do 4 and 5. Byte
    identity is tested on the test scene's mesh in ``tests/offline/profile/test_profiler.py``
    (docs/facts.md § DracoPy)."""
    if level == 2:
        return 1
    if level == 5 and qt == IMPLICIT_QT:
        return 4
    return level


def encode_geometry(mesh: Mesh, qp: int, qt: int, level: int) -> bytes:
    """Draco bytes of positions (``qp`` bits) and texture coordinates (``qt`` bits; none
    for ``qt`` 0), no normals. Draco may merge identical (position, uv) vertices and
    reorder vertices and triangles; the set of oriented triangles is what it keeps."""
    qp, qt, level = check_knob("qp", qp), check_knob("qt", qt), check_knob("draco_cl", level)
    if mesh.n_faces == 0:
        raise InputError("cannot Draco-encode a mesh without triangles")
    if qt == IMPLICIT_QT:
        return encode_positions(mesh, qp, level)
    try:
        return bytes(
            DracoPy.encode(
                mesh.vertices,
                mesh.faces,
                quantization_bits=qp,
                compression_level=level,
                tex_coord=mesh.uvs.astype(np.float64),  # DracoPy wants float64 (docs/facts.md)
                tex_coord_quantization_bits=qt,
                preserve_order=False,
            )
        )
    except DracoPy.EncodingFailedException as exc:
        raise InputError(f"Draco could not encode the mesh: {exc}") from exc


def decode_geometry(data: bytes, atlas_size: tuple[int, int] | None = None, patch: int = 1) -> Mesh:
    """The mesh a Draco decoder (three's DRACOLoader) sees: positions, uvs, triangles. A
    geometry without texture coordinates (``qt`` 0) needs the atlas' ``(width, height)``
    and its ``patch``: its triangle k takes patch slot k (``layout.implicit_mesh``)."""
    decoded = draco_mesh(data)
    if decoded.tex_coord is None:
        if atlas_size is None:
            raise InputError(
                "Draco geometry has no texture coordinates (implicit texel addressing): "
                "decode it with the atlas size"
            )
        return implicit_mesh(
            decoded.points, decoded.faces, int(atlas_size[0]), int(atlas_size[1]), patch
        )
    try:
        return Mesh(
            vertices=np.asarray(decoded.points, dtype=np.float32),
            uvs=np.asarray(decoded.tex_coord, dtype=np.float32),
            faces=np.asarray(decoded.faces, dtype=np.int64),
        )
    except InputError as exc:
        raise InputError(f"malformed Draco geometry: {exc}") from exc


def draco_dequantized(values: NDArray[np.float32], bits: int) -> NDArray[np.float32]:
    """``values`` (N, C) as a Draco decoder returns them from ``bits``-bit quantization, in
    float32 as Draco computes them: one range for all components (the largest extent, 1
    where all values are equal) from each component's minimum over all N values, q =
    floor((x - min) * ((2^bits - 1) / range) + 0.5), decoded as q * (range / (2^bits - 1))
    + min (Draco's attribute quantization transform, quantizer and dequantizer). Pure."""
    v = np.asarray(values, dtype=np.float32)
    cols = np.ascontiguousarray(v.T)  # a reduction along rows of (N, C) is ~40x slower
    lo = cols.min(axis=1)
    extent = np.float32((cols.max(axis=1) - lo).max())
    if extent == 0:
        extent = np.float32(1.0)
    top = np.float32((1 << bits) - 1)
    q = np.floor((v - lo) * np.float32(top / extent) + np.float32(0.5))
    out: NDArray[np.float32] = (q * np.float32(extent / top) + lo).astype(np.float32)
    return out


def quantized_mesh(mesh: Mesh, qp: int, qt: int) -> Mesh:
    """The mesh a client decodes from any level at (qp, qt) (the set of triangles is the
    same at every level). For ``qt`` > 0: what level 0 decodes — the triangles in the
    original order, each from the same first corner, every value quantized as Draco does
    (``draco_dequantized``: equal, value for value, to decoding a level-0 encode, which it
    replaces, so profiling renders a geometry without a codec round trip).
    For ``qt`` 0: the decoded positions in the original triangle order with the original
    UVs, which renders as the decoder's mesh on its atlas (``layout.quantized_original``)
    with one texel per triangle; patches of ``K > 1`` render through
    ``layout.client_geometry`` instead (``decoded_representation``)."""
    qp, qt = check_knob("qp", qp), check_knob("qt", qt)
    if qt == IMPLICIT_QT:
        return quantized_original(mesh, qp)
    if mesh.n_faces == 0:
        raise InputError("cannot Draco-encode a mesh without triangles")
    return Mesh(draco_dequantized(mesh.vertices, qp), draco_dequantized(mesh.uvs, qt), mesh.faces)


# -- MLP: MobileNeRF's mlp.json ---------------------------------------------------------
def _json_floats(a: NDArray[np.float32]) -> list[Any]:
    """Nested lists of Python floats that print as the shortest text reading back as the
    same float32 (the exact float32 value where the shortest text would not)."""
    flat = np.ascontiguousarray(a, dtype=np.float32).ravel()
    short = np.array([float(str(x)) for x in flat], dtype=np.float64)
    exact = np.where(short.astype(np.float32) == flat, short, flat.astype(np.float64))
    out: list[Any] = exact.reshape(a.shape).tolist()
    return out


def encode_mlp(weights: MLPWeights, *, width: int, bits: int, finetuned: bool) -> bytes:
    """MobileNeRF's ``mlp.json`` (``0_weights`` [in][out] … ``2_bias``, ``obj_num``) plus
    ``width``, ``bits``, ``finetuned``; compact, sorted keys, exact float32 round trip."""
    if check_knob("width", width) != weights.width:
        raise InputError(f"MLP has width {weights.width}, not the variant's width {width}")
    record: dict[str, Any] = {
        "0_weights": _json_floats(weights.w0),
        "1_weights": _json_floats(weights.w1),
        "2_weights": _json_floats(weights.w2),
        "0_bias": _json_floats(weights.b0),
        "1_bias": _json_floats(weights.b1),
        "2_bias": _json_floats(weights.b2),
        "obj_num": 1,
        "width": width,
        "bits": check_knob("bd", bits),
        "finetuned": bool(finetuned),
    }
    text = json.dumps(record, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return text.encode("ascii")


def decode_mlp(data: bytes) -> MLPWeights:
    """The weights of an ``mlp.json`` (ours or MobileNeRF's own, without metadata)."""
    try:
        obj = json.loads(data)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError
        raise InputError(f"malformed mlp.json: {exc}") from exc
    if not isinstance(obj, dict):
        raise InputError("malformed mlp.json: expected a JSON object")
    weights = MLPWeights.from_mobilenerf(obj)
    if obj.get("width", weights.width) != weights.width:
        raise InputError(f"mlp.json says width {obj['width']!r} but holds width {weights.width}")
    return weights


def variant_mlp(rep: Representation, width: int, bits: int) -> tuple[MLPWeights, bool]:
    """(the MLP a (width, bits) variant ships, whether it is an SMF fine-tuned copy)."""
    return rep.mlp.for_variant(width, bits), (width, bits) in rep.mlp.finetuned


# -- whole variants ---------------------------------------------------------------------
def encode_variant(rep: Representation, knobs: Knobs) -> dict[str, bytes]:
    """All four blobs of a variant by role (``BLOB_ROLES``)."""
    check_width(knobs, rep.widths)
    geometry = encode_geometry(rep.mesh, knobs.qp, knobs.qt, knobs.draco_cl)
    atlas = layout_atlas(rep, atlas_layout(knobs), geometry)
    feat0, feat1 = encode_textures(atlas, knobs.bd, knobs.cf, knobs.cs, knobs.png_cl)
    weights, finetuned = variant_mlp(rep, knobs.width, knobs.bd)
    return {
        "geometry": geometry,
        "feat0": feat0,
        "feat1": feat1,
        "mlp": encode_mlp(weights, width=knobs.width, bits=knobs.bd, finetuned=finetuned),
    }


def decoded_representation(rep: Representation, knobs: Knobs) -> Representation:
    """What a client decoding ``knobs`` sees, for profiling renders: the Draco-decoded mesh
    at (qp, qt), the atlas at ``bd`` bits, and ``rep.mlp`` unchanged (its
    ``for_variant(width, bd)`` is the variant's MLP; JSON round-trips it exactly).
    Render with ``SceneRenderer.for_variant(dec, width=knobs.width, bits=knobs.bd)``:
    truncating an already truncated atlas changes nothing."""
    check_width(knobs, rep.widths)
    if knobs.implicit and rep.patch > 1:  # turned triangles resample: the client's own view
        mesh, sources = client_geometry(
            rep.mesh, rep.atlas.width, rep.atlas.height, rep.patch, knobs.qp
        )
        return dataclasses.replace(
            rep, mesh=mesh, atlas=at_bits(remapped_atlas(rep.atlas, sources), knobs.bd)
        )
    return dataclasses.replace(
        rep, mesh=quantized_mesh(rep.mesh, knobs.qp, knobs.qt), atlas=at_bits(rep.atlas, knobs.bd)
    )
