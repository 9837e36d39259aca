"""Implicit texel addressing (``qt`` 0, offline/encode/layout.py): a geometry blob without texture
coordinates whose decoded triangle k takes patch slot k of an atlas written in that order."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nerfhub.cache.knobs import Knobs, baseline_knobs, knob_values
from nerfhub.errors import InputError
from nerfhub.offline.encode.encoders import (
    atlas_layout,
    decode_geometry,
    decode_png,
    decoded_representation,
    encode_geometry,
    encode_variant,
)
from nerfhub.offline.encode.layout import (
    decode_positions,
    draco_match,
    draco_order,
    encode_positions,
    face_slots,
    first_corners,
    implicit_atlas,
    implicit_coders,
)
from nerfhub.offline.render.metrics import psnr
from nerfhub.offline.render.reference import SceneRenderer
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.mlp import MLPWeights, SlimmableMLP
from nerfhub.offline.scene.representation import Representation
from nerfhub.offline.train.surface import texel_atlas
from tests.offline.encode.test_encoders import sphere_mesh
from tests.offline.scenes import head_on_camera


def one_texel_scene(seed: int = 0, patch: int = 1) -> Representation:
    """A cube-sphere with ``patch``-texel patches (1: one texel per triangle) and random
    features: any texel given to the wrong triangle, or turned within it, shows."""
    sphere = sphere_mesh(n=6)
    tm = texel_atlas(sphere.vertices, sphere.faces, patch=patch)
    rng = np.random.default_rng(seed)
    f = rng.integers(1, 256, (tm.atlas_height, tm.atlas_width, 8), dtype=np.uint8)
    atlas = FeatureAtlas(feat0=f[..., :4].copy(), feat1=f[..., 4:].copy())
    return Representation(
        scene_type="synthetic",
        mesh=tm.mesh,
        atlas=atlas,
        mlp=SlimmableMLP(MLPWeights.random(16, seed=1), (16,)),
        patch=patch,
    )


def render(rep: Representation, width: int = 16, bits: int = 8) -> np.ndarray:
    cam = head_on_camera(size=64, distance=2.5)
    return SceneRenderer.for_variant(rep, width=width, bits=bits).render(cam).rgb


def client_view(rep: Representation, knobs: Knobs) -> Representation:
    """What a browser decodes from the variant's bytes (the atlas size gives qt 0's UVs)."""
    blobs = encode_variant(rep, knobs)
    atlas = FeatureAtlas(decode_png(blobs["feat0"]), decode_png(blobs["feat1"]))
    mesh = decode_geometry(blobs["geometry"], (atlas.width, atlas.height), rep.patch)
    return Representation(
        scene_type=rep.scene_type, mesh=mesh, atlas=atlas, mlp=rep.mlp, patch=rep.patch
    )


def test_qt_0_is_a_knob_value_beyond_table_1() -> None:
    assert knob_values("qt") == (0, 10, 11, 12, 13, 14)
    k = Knobs.from_id("w16-bd4-cf5-cs1-pl9-qp11-qt0-dl6")
    assert k.implicit
    assert atlas_layout(k) == 1
    assert Knobs.from_id(k.id) == k
    assert atlas_layout(Knobs.from_dict(16, {**k.as_dict(), "draco_cl": 0})) == 0
    assert atlas_layout(baseline_knobs(16)) == -1  # MobileNeRF's format keeps its UVs
    for bad in (1, 9):
        with pytest.raises(InputError, match="qt"):
            Knobs.from_dict(16, {**k.as_dict(), "qt": bad})


def test_draco_order_is_one_to_one_and_the_same_for_every_qp() -> None:
    rep = one_texel_scene()
    for level in (0, 6):
        order = draco_order(rep.mesh, level)
        assert sorted(order.tolist()) == list(range(rep.mesh.n_faces))
        _, faces14 = decode_positions(encode_positions(rep.mesh, 14, level))
        for qp in (8, 11):
            _, faces = decode_positions(encode_positions(rep.mesh, qp, level))
            np.testing.assert_array_equal(faces, faces14)


def test_the_client_sees_the_trained_texels_on_the_trained_triangles() -> None:
    rep = one_texel_scene()
    reference = render(rep)
    for level in (0, 6):
        k = Knobs(16, 8, 10, 0, 9, 14, 0, level)
        seen = client_view(rep, k)
        assert psnr(render(seen), reference) >= 45.0  # only the positions are quantized
        # what profiling renders for qt 0 is the client's image (up to pixels on edges,
        # where the decoder's rotated vertex order can give the pixel to the neighbour)
        assert psnr(render(decoded_representation(rep, k)), render(seen)) >= 50.0
    # a wrong order would scramble the texels: the test can fail
    k = Knobs(16, 8, 10, 0, 9, 14, 0, 6)
    blobs = encode_variant(rep, k)
    atlas = FeatureAtlas(decode_png(blobs["feat0"]), decode_png(blobs["feat1"]))
    wrong = implicit_atlas(rep.atlas, rep.mesh, draco_order(rep.mesh, 0))
    assert not np.array_equal(atlas.feat0, wrong.feat0)


def test_implicit_geometry_is_smaller_at_every_qp() -> None:
    rep = one_texel_scene()
    for qp in (8, 14):
        assert len(encode_geometry(rep.mesh, qp, 0, 6)) < len(encode_geometry(rep.mesh, qp, 10, 6))


def test_qt_0_needs_the_atlas_size_and_a_patch_layout() -> None:
    rep = one_texel_scene()
    data = encode_geometry(rep.mesh, 11, 0, 6)
    with pytest.raises(InputError, match="atlas size"):
        decode_geometry(data)
    assert decode_geometry(data, (rep.atlas.width, rep.atlas.height)).n_faces == rep.mesh.n_faces
    # UVs of no patch layout (the atlas read as another patch size) are refused
    patched = one_texel_scene(patch=3)
    with pytest.raises(InputError, match="patch layout"):
        face_slots(patched.mesh, patched.atlas.width, patched.atlas.height, 2)
    np.testing.assert_array_equal(
        face_slots(patched.mesh, patched.atlas.width, patched.atlas.height, 3),
        np.arange(patched.mesh.n_faces),
    )


@pytest.mark.parametrize("patch", [2, 4])
def test_patches_address_implicitly_with_the_edgebreaker(patch: int) -> None:
    sphere = sphere_mesh(n=6)
    faces = first_corners(sphere.vertices, sphere.faces)
    tm = texel_atlas(sphere.vertices, faces, patch=patch)
    rng = np.random.default_rng(3)
    f = rng.integers(1, 256, (tm.atlas_height, tm.atlas_width, 8), dtype=np.uint8)
    rep = Representation(
        scene_type="synthetic",
        mesh=tm.mesh,
        atlas=FeatureAtlas(feat0=f[..., :4].copy(), feat1=f[..., 4:].copy()),
        mlp=SlimmableMLP(MLPWeights.random(16, seed=1), (16,)),
        patch=patch,
    )
    assert implicit_coders(patch) == (1,)
    # trained from the edgebreaker's first corners, most triangles arrive unturned
    _, turn = draco_match(rep.mesh, 6)
    assert (turn == 0).mean() > 0.8
    k = Knobs(16, 8, 10, 0, 9, 14, 0, 6)
    seen = client_view(rep, k)
    # profiling renders exactly what the client draws, resampled triangles included
    assert psnr(render(decoded_representation(rep, k)), render(seen)) >= 50.0
    # the turned triangles' resampling is the only loss: random texels show it, bounded
    assert psnr(render(seen), render(rep)) >= 30.0
    # without the first corners, many more triangles are turned: the rule is doing work
    plain = texel_atlas(sphere.vertices, sphere.faces, patch=patch)
    _, plain_turn = draco_match(dataclasses.replace(rep, mesh=plain.mesh).mesh, 6)
    assert (plain_turn == 0).mean() < (turn == 0).mean() - 0.2
    # the geometry is the smaller for it, as with one texel per triangle
    assert len(encode_variant(rep, k)["geometry"]) < len(
        encode_variant(rep, Knobs(16, 8, 10, 0, 9, 14, 12, 6))["geometry"]
    )
    # the sequential coder starts triangles elsewhere: refused, not scrambled
    with pytest.raises(InputError, match="edgebreaker"):
        encode_variant(rep, Knobs(16, 8, 10, 0, 9, 14, 0, 0))


def test_a_turned_triangle_samples_the_trained_texel_at_each_texels_point() -> None:
    from nerfhub.offline.encode.layout import implicit_sources
    from nerfhub.offline.scene.patches import PatchLayout

    sphere = sphere_mesh(n=3)
    tm = texel_atlas(sphere.vertices, sphere.faces, patch=3)
    n = tm.mesh.n_faces
    order = np.arange(n)
    turn = np.zeros(n, np.int64)
    turn[0], turn[3] = 1, 2
    src = implicit_sources(tm.mesh, tm.atlas_width, tm.atlas_height, 3, order, turn)
    layout = PatchLayout(n, 3, tm.atlas_width, tm.atlas_height)
    texels = layout.texels_of_faces()
    np.testing.assert_array_equal(src[texels[1]], texels[1])  # unturned: the same texels
    bary = layout.texel_barycentrics()
    for t, r in ((0, 1), (3, 2)):
        # decoded vertex i is original vertex (i − r) mod 3: the same point of the triangle
        want = layout.texel_at(np.full(len(bary), t), np.roll(bary, -r, axis=1))
        np.testing.assert_array_equal(src[texels[t]], want)
        assert not np.array_equal(src[texels[t]], texels[t])
