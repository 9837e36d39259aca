"""Variant encoders (paper §3.2.2, Table 1): knobs, PNG, bit depth, Draco, MLP JSON.

The round-trip tests are the proofs the profiler relies on: CF, CS and PNG-CL never change
the decoded textures, and Draco-CL never changes the decoded triangles.
"""

from __future__ import annotations

import io
import itertools
import json

import DracoPy
import imagecodecs
import numpy as np
import pytest
from PIL import Image

from nerfhub.cache.knobs import BASELINE_ENCODING, Knobs, baseline_knobs
from nerfhub.cache.schema import MEDIA_TYPES
from nerfhub.errors import InputError
from nerfhub.offline.encode.encoders import (
    PNG_FILTERS,
    ZLIB_STRATEGIES,
    check_width,
    decode_geometry,
    decode_mlp,
    decode_png,
    decoded_representation,
    encode_feature_png,
    encode_geometry,
    encode_mlp,
    encode_textures,
    encode_variant,
    geometry_key,
    quality_key,
    quantized_mesh,
    texture_key,
    variant_mlp,
)
from nerfhub.offline.render.metrics import psnr
from nerfhub.offline.render.reference import SceneRenderer
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.mlp import MLPWeights, SlimmableMLP
from nerfhub.offline.scene.representation import Representation
from tests.offline.scenes import head_on_camera

ATLAS = 48
EXAMPLE = Knobs(width=16, bd=4, cf=5, cs=1, png_cl=9, qp=11, qt=12, draco_cl=6)


def sphere_mesh(n: int = 5, atlas: int = ATLAS) -> Mesh:
    """A unit cube-sphere of 6·n²·2 triangles, each owning its 3 vertices (as our meshes
    do); each quad gets its own cell of the atlas, UVs at texel centres (MobileNeRF)."""
    g = np.linspace(-1.0, 1.0, n + 1)
    quads = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            a, b = np.meshgrid(g, g, indexing="ij")
            p = np.zeros((n + 1, n + 1, 3))
            p[..., axis], p[..., (axis + 1) % 3], p[..., (axis + 2) % 3] = sign, a, b
            p /= np.linalg.norm(p, axis=-1, keepdims=True)
            q = np.stack([p[:-1, :-1], p[1:, :-1], p[1:, 1:], p[:-1, 1:]], axis=2)
            quads.append(q.reshape(-1, 4, 3)[:, ::-1] if sign < 0 else q.reshape(-1, 4, 3))
    q = np.concatenate(quads)
    cells = int(np.ceil(np.sqrt(len(q))))
    cell = np.stack([np.arange(len(q)) % cells, np.arange(len(q)) // cells], -1)
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    uv = (cell[:, None, :] + 0.1 + 0.8 * corners) / cells
    uv = (np.floor(uv * atlas) + 0.5) / atlas
    tri = [0, 1, 2, 0, 2, 3]
    v = q[:, tri].reshape(-1, 3).astype(np.float32)
    t = uv[:, tri].reshape(-1, 2).astype(np.float32)
    return Mesh(v, t, np.arange(len(v), dtype=np.int32).reshape(-1, 3))


def random_atlas(seed: int = 0, size: int = ATLAS) -> FeatureAtlas:
    """Smooth features plus noise; a transparent block and opaque texels with tiny
    feature 0 (which truncation must keep opaque)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size]
    base = (x[..., None] * 3 + y[..., None] * np.arange(1, 9)) % 256
    f = np.clip(base + rng.integers(-6, 7, base.shape), 0, 255).astype(np.uint8)
    f[:8, :8, 0] = 0
    f[10:14, :, 0] = rng.integers(1, 4, (4, size))
    return FeatureAtlas(feat0=f[..., :4].copy(), feat1=f[..., 4:].copy())


def scene() -> Representation:
    master = MLPWeights.random(16, seed=1)
    return Representation(
        scene_type="synthetic",
        mesh=sphere_mesh(),
        atlas=random_atlas(),
        mlp=SlimmableMLP(master, (8, 16), {(8, 4): MLPWeights.random(8, seed=2)}),
    )


# -- knobs: what each blob depends on (the knobs themselves: tests/cache/test_knobs.py) ---
def test_blob_keys() -> None:
    assert texture_key(EXAMPLE) == (4, 5, 1, 9, -1)  # -1: the trained atlas order
    assert geometry_key(EXAMPLE) == (11, 12, 6)
    assert quality_key(EXAMPLE) == (16, 4, 11, 12)


def test_baseline_is_mobilenerfs_encoding() -> None:
    k = baseline_knobs(16)
    assert k.as_dict() == dict(BASELINE_ENCODING)
    assert (k.bd, PNG_FILTERS[k.cf][0], ZLIB_STRATEGIES[k.cs], k.png_cl) == (8, "all", "default", 9)
    assert geometry_key(k) == (14, 14, 6)
    # CF "all" with the default strategy is exactly libpng's default encoding
    rgba = random_atlas().feat0
    assert encode_feature_png(rgba, k.cf, k.cs, k.png_cl) == imagecodecs.png_encode(rgba, level=9)


def test_check_width_names_the_model_widths() -> None:
    check_width(EXAMPLE, (16, 32))
    with pytest.raises(InputError, match=r"\(32, 64\)"):
        check_width(EXAMPLE, (32, 64))


# -- PNG --------------------------------------------------------------------------------
def test_filter_table_uses_libpng_bits() -> None:
    # libpng png.h: PNG_FILTER_NONE 0x08, SUB 0x10, UP 0x20, AVG 0x40, PAETH 0x80
    assert [int(f) for f in imagecodecs.PNG.FILTER if f.name != "NO"][:5] == [8, 16, 32, 64, 128]
    masks = [m for _, m in PNG_FILTERS]
    assert len(set(masks)) == len(PNG_FILTERS) == 11
    assert masks[:5] == [8, 16, 32, 64, 128]
    assert all(bin(m).count("1") >= 2 and m & ~0xF8 == 0 for m in masks[5:])
    assert masks[10] == int(imagecodecs.PNG.FILTER.ALL) == 0xF8
    assert [int(s) for s in imagecodecs.PNG.STRATEGY] == list(range(len(ZLIB_STRATEGIES)))


@pytest.mark.parametrize("cf", range(11))
def test_png_is_lossless_for_every_filter_and_strategy(cf: int) -> None:
    rgba = random_atlas().feat0
    for cs in range(5):
        for level in (1, 9):
            np.testing.assert_array_equal(decode_png(encode_feature_png(rgba, cf, cs, level)), rgba)


def test_png_is_lossless_at_every_level() -> None:
    rgba = random_atlas().feat1
    for level in range(10):
        np.testing.assert_array_equal(decode_png(encode_feature_png(rgba, 10, 0, level)), rgba)


def test_png_is_standard_rgba8() -> None:
    rgba = random_atlas().feat0
    data = encode_feature_png(rgba, 4, 1, 9)
    assert data[24:26] == bytes([8, 6])  # IHDR: bit depth 8, colour type 6 (RGBA)
    with Image.open(io.BytesIO(data)) as im:
        assert (im.format, im.mode, im.size) == ("PNG", "RGBA", (ATLAS, ATLAS))
        np.testing.assert_array_equal(np.asarray(im), rgba)
    # a 1-bit-deep image stays RGBA8 (no palette or bit-depth reduction)
    assert encode_feature_png(rgba & 0x80, 10, 0, 9)[24:26] == bytes([8, 6])


def test_png_knobs_change_the_size() -> None:
    rgba = random_atlas().feat0
    assert len({len(encode_feature_png(rgba, cf, 0, 9)) for cf in range(11)}) > 5
    assert len({len(encode_feature_png(rgba, 10, cs, 9)) for cs in range(5)}) > 2
    assert len({len(encode_feature_png(rgba, 10, 0, level)) for level in range(10)}) > 2


def test_png_encoder_rejects_bad_knobs_and_shapes() -> None:
    rgba = random_atlas().feat0
    for args, name in (((11, 0, 9), "cf"), ((0, 5, 9), "cs"), ((0, 0, 10), "png_cl")):
        with pytest.raises(InputError, match=name):
            encode_feature_png(rgba, *args)
    for bad in (rgba[..., :3], rgba.astype(np.uint16), rgba[:0]):
        with pytest.raises(InputError, match=r"\(H, W, 4\) uint8"):
            encode_feature_png(bad, 10, 0, 9)


def test_png_decoder_rejects_other_files() -> None:
    data = encode_feature_png(random_atlas().feat0, 10, 0, 9)
    rgb = io.BytesIO()
    Image.new("RGB", (4, 4)).save(rgb, format="PNG")
    for bad, match in (
        (b"", "not a PNG"),
        (b"GIF89a" + bytes(40), "not a PNG"),
        (rgb.getvalue(), "colour type 2"),
        (imagecodecs.png_encode(np.zeros((4, 4, 4), np.uint16)), "bit depth 16"),
        (data[: len(data) // 2], "unreadable"),
    ):
        with pytest.raises(InputError, match=match):
            decode_png(bad)


@pytest.mark.parametrize("bits", range(1, 9))
def test_bit_depth_keeps_exactly_the_top_bits_and_opacity(bits: int) -> None:
    atlas = random_atlas()
    mask = (0xFF << (8 - bits)) & 0xFF
    f0, f1 = (decode_png(b) for b in encode_textures(atlas, bits, 4, 0, 6))
    np.testing.assert_array_equal(f1, atlas.feat1 & mask)
    np.testing.assert_array_equal(f0[..., 1:], atlas.feat0[..., 1:] & mask)
    opaque = atlas.feat0[..., 0] > 0
    lifted = opaque & (atlas.feat0[..., 0] & mask == 0)
    assert lifted.any() == (bits < 8)  # the rows of feature 0 in 1..3 vanish below 8 bits
    expected0 = np.where(lifted, 1 << (8 - bits), atlas.feat0[..., 0] & mask)
    np.testing.assert_array_equal(f0[..., 0], expected0)
    np.testing.assert_array_equal(f0[..., 0] > 0, opaque)


# -- Draco ------------------------------------------------------------------------------
def triangle_set(mesh: Mesh) -> list[tuple[tuple[float, ...], ...]]:
    """Oriented triangles as (x, y, z, u, v) corners, each rotated to start at its
    smallest corner (orientation kept), sorted: independent of vertex and face order."""
    corners = np.concatenate([mesh.vertices, mesh.uvs], axis=1)[mesh.faces].tolist()
    out = []
    for tri in corners:
        k = min(range(3), key=lambda i: tri[i])
        out.append(tuple(tuple(tri[(k + j) % 3]) for j in range(3)))
    return sorted(out)


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two point sets in the max-norm."""
    d = np.abs(a[:, None, :].astype(np.float64) - b[None, :, :]).max(axis=-1)
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def quantization_bound(values: np.ndarray, bits: int) -> float:
    """Draco quantizes every axis with one step ``extent / (2^bits − 1)`` (extent = the
    largest per-axis range), rounding to nearest: the error is at most half a step."""
    extent = float((values.max(axis=0) - values.min(axis=0)).max())
    return extent / (2 * (2**bits - 1)) * 1.001 + 1e-6


@pytest.mark.parametrize(("qp", "qt"), [(6, 10), (11, 12), (14, 14)])
def test_draco_keeps_triangles_within_the_quantization_step(qp: int, qt: int) -> None:
    mesh = sphere_mesh()
    out = decode_geometry(encode_geometry(mesh, qp, qt, 6))
    assert out.n_faces == mesh.n_faces
    assert out.n_vertices <= mesh.n_vertices
    assert hausdorff(mesh.vertices, out.vertices) <= quantization_bound(mesh.vertices, qp)
    assert hausdorff(mesh.uvs, out.uvs) <= quantization_bound(mesh.uvs, qt)


@pytest.mark.parametrize(("qp", "qt"), [(6, 10), (14, 14)])
def test_every_draco_level_decodes_to_the_same_triangles(qp: int, qt: int) -> None:
    mesh = sphere_mesh()
    blobs = [encode_geometry(mesh, qp, qt, level) for level in range(7)]
    assert len({len(b) for b in blobs}) > 1  # the level does change the bytes
    reference = triangle_set(quantized_mesh(mesh, qp, qt))
    assert len(set(reference)) == mesh.n_faces
    for b in blobs:
        assert triangle_set(decode_geometry(b)) == reference


def awkward_mesh(seed: int) -> Mesh:
    """Shared vertices, positions repeated with other UVs, near-duplicates that merge at low
    qp, a quarter of the vertices unreferenced and far away (they still set Draco's range),
    repeated triangles; an off-centre scale."""
    rng = np.random.default_rng(seed)
    k = 400
    base = rng.uniform(-1.0, 1.0, (k, 3)) * rng.uniform(0.1, 10.0)
    near = base + rng.normal(0.0, 1e-4, base.shape)
    vertices = np.concatenate([base, near, base, rng.uniform(5.0, 6.0, (k, 3))])
    uvs = rng.uniform(0.0, 1.0, (4 * k, 2))
    i = rng.integers(0, k, 1500)
    faces = np.concatenate(
        [np.stack([i, i + k, (i + 1) % k], 1), np.stack([i, i + 2 * k, (i + 3) % k], 1)]
    )
    return Mesh(vertices, uvs, faces)


@pytest.mark.parametrize(
    "mesh",
    [sphere_mesh(), awkward_mesh(0), awkward_mesh(1)],
    ids=["sphere", "awkward0", "awkward1"],
)
def test_quantized_mesh_is_a_level_0_decode_value_for_value(mesh: Mesh) -> None:
    """``quantized_mesh`` (qt > 0) computes Draco's quantization instead of encoding and
    decoding at level 0: every corner of every triangle, in order, bit for bit the same."""
    for qp, qt in itertools.product(range(6, 15), range(10, 15)):
        ours = quantized_mesh(mesh, qp, qt)
        draco = decode_geometry(encode_geometry(mesh, qp, qt, 0))
        assert ours.n_faces == draco.n_faces == mesh.n_faces
        for a, b in ((ours.vertices, draco.vertices), (ours.uvs, draco.uvs)):
            assert a.dtype == b.dtype == np.float32
            np.testing.assert_array_equal(a[ours.faces], b[draco.faces], err_msg=f"qp {qp} qt {qt}")


def test_more_position_bits_give_smaller_errors() -> None:
    mesh = sphere_mesh()
    errors = [
        hausdorff(mesh.vertices, quantized_mesh(mesh, qp, 14).vertices) for qp in (6, 8, 10, 12, 14)
    ]
    assert all(a > b for a, b in itertools.pairwise(errors))


def test_draco_decoder_rejects_malformed_bytes() -> None:
    mesh = sphere_mesh(2)
    good = encode_geometry(mesh, 11, 12, 6)
    no_uv = DracoPy.encode(mesh.vertices, mesh.faces, quantization_bits=11)
    points = DracoPy.encode(mesh.vertices, quantization_bits=11)
    for bad, match in (
        (b"", "malformed"),
        (b"DRACO", "malformed"),
        (b"definitely not a mesh" * 5, "malformed"),
        (good[: len(good) // 2], "malformed"),
        (encode_feature_png(random_atlas().feat0, 0, 0, 1), "malformed"),
        (no_uv, "texture coordinates"),
        (points, "point cloud"),
    ):
        with pytest.raises(InputError, match=match):
            decode_geometry(bad)


def test_draco_encoder_rejects_bad_knobs() -> None:
    mesh = sphere_mesh(2)
    for args, name in (((5, 12, 6), "qp"), ((11, 15, 6), "qt"), ((11, 12, 7), "draco_cl")):
        with pytest.raises(InputError, match=name):
            encode_geometry(mesh, *args)


# -- MLP --------------------------------------------------------------------------------
def bit_pattern_mlp(width: int, seed: int = 0) -> MLPWeights:
    """Weights from random float32 bit patterns: every exponent, subnormals included."""
    rng = np.random.default_rng(seed)
    ref = MLPWeights.random(width)

    def arr(shape: tuple[int, ...]) -> np.ndarray:
        a = rng.integers(0, 2**32, shape, dtype=np.uint64).astype(np.uint32).view(np.float32)
        return np.where(np.isfinite(a), a, np.float32(0.5))

    return MLPWeights(
        **{k: arr(getattr(ref, k).shape) for k in ("w0", "b0", "w1", "b1", "w2", "b2")}
    )


@pytest.mark.parametrize("weights", [MLPWeights.random(16, seed=3), bit_pattern_mlp(8)])
def test_mlp_json_round_trips_float32_exactly(weights: MLPWeights) -> None:
    out = decode_mlp(encode_mlp(weights, width=weights.width, bits=8, finetuned=False))
    for k in ("w0", "b0", "w1", "b1", "w2", "b2"):
        np.testing.assert_array_equal(getattr(out, k), getattr(weights, k), strict=True)


def test_mlp_json_has_mobilenerf_layout_and_metadata() -> None:
    weights = MLPWeights.random(16, seed=3)
    data = encode_mlp(weights, width=16, bits=4, finetuned=True)
    obj = json.loads(data)
    assert data == json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()
    assert (obj["obj_num"], obj["width"], obj["bits"], obj["finetuned"]) == (1, 16, 4, True)
    shapes = {k: np.asarray(obj[k]).shape for k in obj if k[0] in "012"}
    assert shapes == {
        "0_weights": (11, 16),
        "1_weights": (16, 16),
        "2_weights": (16, 3),
        "0_bias": (16,),
        "1_bias": (16,),
        "2_bias": (3,),
    }
    assert len(data) < 12 * weights.w0.size * 3  # shortest float32 text, not 17 digits


def test_mlp_codec_rejects_mismatches_and_garbage() -> None:
    weights = MLPWeights.random(16, seed=3)
    with pytest.raises(InputError, match="width 16, not the variant's width 32"):
        encode_mlp(weights, width=32, bits=8, finetuned=False)
    obj = json.loads(encode_mlp(weights, width=16, bits=8, finetuned=False))
    for bad, match in (
        (b"{", "malformed mlp.json"),
        (b"\xff\xfe", "malformed mlp.json"),
        (b"[1, 2]", "expected a JSON object"),
        (json.dumps({**obj, "width": 32}).encode(), "says width 32"),
        (json.dumps({k: v for k, v in obj.items() if k != "1_bias"}).encode(), "1_bias"),
    ):
        with pytest.raises(InputError, match=match):
            decode_mlp(bad)


def test_variant_mlp_flags_the_fine_tuned_copy() -> None:
    rep = scene()
    tuned, is_tuned = variant_mlp(rep, 8, 4)
    assert is_tuned
    assert tuned is rep.mlp.finetuned[(8, 4)]
    sliced, is_tuned = variant_mlp(rep, 8, 5)
    assert not is_tuned
    np.testing.assert_array_equal(sliced.w1, rep.mlp.master.sliced(8).w1)


# -- whole variants ---------------------------------------------------------------------
def test_encode_variant_gives_every_role_decodable() -> None:
    rep = scene()
    knobs = Knobs.from_dict(8, {**EXAMPLE.as_dict(), "bd": 4})
    blobs = encode_variant(rep, knobs)
    assert set(blobs) == set(MEDIA_TYPES)
    assert decode_geometry(blobs["geometry"]).n_faces == rep.mesh.n_faces
    np.testing.assert_array_equal(decode_png(blobs["feat1"]), rep.atlas_at(4).feat1)
    assert json.loads(blobs["mlp"])["finetuned"] is True
    np.testing.assert_array_equal(decode_mlp(blobs["mlp"]).w0, rep.mlp.finetuned[(8, 4)].w0)
    with pytest.raises(InputError, match="widths"):
        encode_variant(rep, Knobs.from_dict(12, EXAMPLE.as_dict()))


def render(rep: Representation, knobs: Knobs) -> np.ndarray:
    cam = head_on_camera(size=48, distance=2.5)
    return SceneRenderer.for_variant(rep, width=knobs.width, bits=knobs.bd).render(cam).rgb


def test_lossless_knobs_render_like_the_original() -> None:
    rep = scene()
    best = baseline_knobs(16)
    reference = render(rep, best)
    assert psnr(render(decoded_representation(rep, best), best), reference) >= 45.0
    coarse = Knobs.from_dict(16, {**best.as_dict(), "qp": 6, "qt": 10})
    assert psnr(render(decoded_representation(rep, coarse), coarse), reference) < 45.0


def test_decoded_representation_is_the_variant_a_client_sees() -> None:
    rep = scene()
    knobs = Knobs.from_dict(8, {**EXAMPLE.as_dict(), "bd": 4})
    dec = decoded_representation(rep, knobs)
    assert triangle_set(dec.mesh) == triangle_set(
        decode_geometry(encode_variant(rep, knobs)["geometry"])
    )
    np.testing.assert_array_equal(dec.atlas.feat0, rep.atlas_at(4).feat0)
    assert dec.mlp.for_variant(8, 4) is rep.mlp.finetuned[(8, 4)]
    cam = head_on_camera(size=48, distance=2.5)
    direct = SceneRenderer(dec.mesh, rep.atlas_at(4), rep.mlp.finetuned[(8, 4)]).render(cam).rgb
    np.testing.assert_array_equal(render(dec, knobs), direct)  # re-truncation is a no-op
