"""The reference renderer on scenes whose pixels can be worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.render.raster import _setup_triangles, rasterize
from nerfhub.offline.render.reference import SceneRenderer, render_view
from nerfhub.offline.scene.atlas import truncate_bits
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.mlp import MLPWeights, SlimmableMLP
from nerfhub.offline.scene.representation import Representation
from tests.offline.scenes import (
    head_on_camera,
    linear_mlp,
    merge,
    quad,
    quadrant_atlas,
    sigmoid,
)


def expected_colour(atlas_feats: np.ndarray) -> np.ndarray:
    """linear_mlp's output: sigmoid of features 0..2 (bytes / 255)."""
    return sigmoid(atlas_feats[:3].astype(np.float64) / 255.0)


def test_textured_quad_head_on_gives_each_texel_its_quadrant() -> None:
    atlas = quadrant_atlas()
    out = SceneRenderer(quad(), atlas, linear_mlp()).render(head_on_camera())
    feats = np.concatenate([atlas.feat0, atlas.feat1], axis=-1)
    # the quad spans pixels 4..11 on both axes; texel row 0 (top) is v in (0.5, 1] = +y = top
    for (rows, cols), (tr, tc) in {
        ((4, 8), (4, 8)): (0, 0),
        ((4, 8), (8, 12)): (0, 1),
        ((8, 12), (4, 8)): (1, 0),
        ((8, 12), (8, 12)): (1, 1),
    }.items():
        block = out.rgb[rows[0] : rows[1], cols[0] : cols[1]]
        np.testing.assert_allclose(
            block, np.broadcast_to(expected_colour(feats[tr, tc]), block.shape), atol=1e-6
        )
    assert np.all(out.coverage[4:12, 4:12] == 1.0)


def test_background_is_white_and_uncovered() -> None:
    out = SceneRenderer(quad(), quadrant_atlas(), linear_mlp()).render(head_on_camera())
    mask = np.ones((16, 16), bool)
    mask[4:12, 4:12] = False
    assert np.all(out.rgb[mask] == 1.0)
    assert np.all(out.coverage[mask] == 0.0)


def test_half_covered_edge_pixels_blend_with_white_by_coverage() -> None:
    # shifting the quad by half a pixel (0.125 world units = 0.5 px at focal 8, distance 2)
    # puts its left and right edges between the two sample columns of the edge pixels
    atlas = quadrant_atlas()
    out = SceneRenderer(quad(shift=(0.125, 0.0)), atlas, linear_mlp()).render(head_on_camera())
    # left edge at x = 4.5 px: pixel 4 keeps its right sample column only -> coverage 0.5
    np.testing.assert_allclose(out.coverage[5:11, 4], 0.5)
    np.testing.assert_allclose(out.coverage[5:11, 12], 0.5)
    feats = np.concatenate([atlas.feat0, atlas.feat1], axis=-1)[0, 0].astype(np.float64) / 255
    # features are averaged with zeros for the empty samples (linear filtering)
    colour = sigmoid(0.5 * feats[:3])
    np.testing.assert_allclose(out.rgb[6, 4], colour * 0.5 + 0.5, atol=1e-5)


def test_transparent_texel_shows_the_background() -> None:
    atlas = quadrant_atlas(transparent=(0, 0))
    out = SceneRenderer(quad(), atlas, linear_mlp()).render(head_on_camera())
    assert np.all(out.rgb[4:8, 4:8] == 1.0)
    assert np.all(out.coverage[4:8, 4:8] == 0.0)
    assert np.all(out.coverage[8:12, 8:12] == 1.0)


def test_alpha_discard_reveals_the_surface_behind() -> None:
    # front quad with a transparent texel over a back quad: the hole shows the back quad
    front = quad(z=0.5, half=0.75)  # projects to the same pixels as the back quad at z=0
    flat = quad(z=0.0)  # the back quad samples texel (1, 1) everywhere
    back = Mesh(flat.vertices, np.full((4, 2), [0.75, 0.25], np.float32), flat.faces)
    atlas = quadrant_atlas(transparent=(0, 0))
    frags = rasterize(merge(front, back), head_on_camera().scaled(2), atlas.alpha)
    hole = frags.face[8:16, 8:16]  # sample rows/cols of texel (0, 0)'s pixels
    assert set(np.unique(hole)) <= {2, 3}  # the back quad's triangles
    assert np.all(frags.texel[8:16, 8:16] == 1 * 2 + 1)
    solid = frags.face[16:24, 16:24]
    assert set(np.unique(solid)) <= {0, 1}  # front quad wins where it is opaque


def test_nearest_surface_wins_regardless_of_draw_order() -> None:
    atlas = quadrant_atlas()
    near, far = quad(z=0.5, half=0.75), quad(z=0.0)
    a = rasterize(merge(near, far), head_on_camera().scaled(2), atlas.alpha)
    b = rasterize(merge(far, near), head_on_camera().scaled(2), atlas.alpha)
    np.testing.assert_array_equal(a.texel, b.texel)
    np.testing.assert_allclose(a.depth[16, 16], 1.5, rtol=1e-6)


def test_shared_diagonal_has_no_holes_and_no_double_cover() -> None:
    # the quad's diagonal passes exactly through sample centres; the tie rule must give
    # each of them to exactly one triangle (no hole)
    frags = rasterize(quad(), head_on_camera().scaled(2), quadrant_atlas().alpha)
    inner = frags.face[8:24, 8:24]
    assert np.all(inner >= 0)
    diag = np.array([inner[k, k] for k in range(16)])
    assert set(diag) <= {0, 1}


def test_fan_around_a_vertex_on_a_sample_centre_covers_every_sample_once() -> None:
    # 8 triangles around a centre vertex that sits exactly on a sample centre
    cam = head_on_camera().scaled(2)
    ring = [(np.cos(t), np.sin(t)) for t in np.linspace(0, 2 * np.pi, 9)[:-1]]
    centre = (1 / 16, 1 / 16)  # world point projecting to sample centre (16.5, 15.5)
    verts = [[centre[0], centre[1], 0.0]] + [[x, y, 0.0] for x, y in ring]
    faces = [[0, 1 + k, 1 + (k + 1) % 8] for k in range(8)]
    mesh = Mesh(np.array(verts, np.float32), np.full((9, 2), 0.25, np.float32), np.array(faces))
    frags = rasterize(mesh, cam, quadrant_atlas().alpha)
    assert frags.face[15, 16] >= 0
    inside = frags.face[10:22, 10:22]
    assert np.all(inside >= 0)


def test_near_plane_clips_instead_of_dropping() -> None:
    # a floor quad running from in front of the camera to behind it
    cam = Camera(
        16,
        16,
        8,
        8,
        8,
        8,
        look_at(np.array([0, 0, 0.5]), np.array([0, 0.0, -1.0]), np.array([0, 1.0, 0])),
    )
    floor = Mesh(
        np.array([[-2, -0.5, 1.0], [2, -0.5, 1.0], [2, -0.5, -4.0], [-2, -0.5, -4.0]], np.float32),
        np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32),
        np.array([[0, 1, 2], [0, 2, 3]]),
    )
    frags = rasterize(floor, cam.scaled(2), quadrant_atlas().alpha)
    assert frags.covered[-4:, :].all()  # the floor right under the camera is drawn
    assert not frags.covered[:8, :].any()  # nothing above the horizon


def test_rendering_is_deterministic_and_independent_of_band_count() -> None:
    rng = np.random.default_rng(3)
    n = 300
    verts = rng.uniform(-1, 1, (n * 3, 3)).astype(np.float32)
    mesh = Mesh(
        verts, rng.uniform(0, 1, (n * 3, 2)).astype(np.float32), np.arange(n * 3).reshape(n, 3)
    )
    atlas = quadrant_atlas(transparent=(1, 0))
    cam = Camera(24, 20, 20, 20, 12, 10, look_at(np.array([0.5, -3.0, 1.0]), np.zeros(3)))
    results = [rasterize(mesh, cam, atlas.alpha, n_bands=b).texel for b in (1, 3, 7, 20)]
    for r in results[1:]:
        np.testing.assert_array_equal(results[0], r)
    renderer = SceneRenderer(mesh, atlas, MLPWeights.random(32, seed=2))
    np.testing.assert_array_equal(renderer.render(cam).rgb, renderer.render(cam).rgb)


def test_triangle_setup_is_in_face_order_whatever_the_chunks() -> None:
    # a cloud around the camera: faces in front, behind, and cut by the near plane
    rng = np.random.default_rng(5)
    n = 2000
    cam = Camera(32, 24, 20, 20, 16, 12, look_at(np.array([0.0, -0.2, 0.1]), np.zeros(3)))
    verts = rng.uniform(-2, 2, (n * 3, 3))
    cam_xyz = verts @ cam.w2c[:3, :3].T + cam.w2c[:3, 3]
    uvs = rng.uniform(0, 1, (n * 3, 2))
    faces = np.arange(n * 3, dtype=np.int64).reshape(n, 3)
    args = (cam_xyz, uvs, faces, cam.fx, cam.fy, cam.cx, cam.cy, 0.5, cam.width, cam.height)
    runs = [_setup_triangles(*args, chunks) for chunks in (1, 3, 8, 64, 5000)]
    for other in runs[1:]:
        for a, b in zip(runs[0], other, strict=True):
            np.testing.assert_array_equal(a, b)
    face_ids = runs[0][5]
    assert (np.diff(face_ids) >= 0).all()  # face order, each face's triangles together
    per_face = np.bincount(face_ids, minlength=n)
    assert {0, 1, 2} <= set(per_face.tolist())  # dropped, kept or cut to one, cut to a quad


def test_width_and_bit_depth_pick_the_variant_mlp_and_atlas() -> None:
    master = MLPWeights.random(32, seed=5)
    tuned = MLPWeights.random(16, seed=6)
    rep = Representation(
        scene_type="synthetic",
        mesh=quad(),
        atlas=quadrant_atlas(),
        mlp=SlimmableMLP(master=master, widths=(16, 32), finetuned={(16, 2): tuned}),
    )
    cam = head_on_camera()
    wide = render_view(rep, cam).rgb
    narrow = render_view(rep, cam, width=16).rgb
    tuned_2 = render_view(rep, cam, width=16, bits=2).rgb
    plain_2 = (
        SceneRenderer(rep.mesh, truncate_bits(rep.atlas, 2), master.sliced(16)).render(cam).rgb
    )
    assert not np.allclose(wide, narrow)
    assert not np.allclose(tuned_2, plain_2)
    np.testing.assert_array_equal(
        tuned_2, SceneRenderer(rep.mesh, truncate_bits(rep.atlas, 2), tuned).render(cam).rgb
    )


@pytest.mark.parametrize("supersample", [1, 2, 3])
def test_supersampling_factor_keeps_interior_pixels(supersample: int) -> None:
    atlas = quadrant_atlas()
    out = SceneRenderer(quad(), atlas, linear_mlp(), supersample=supersample).render(
        head_on_camera()
    )
    feats = np.concatenate([atlas.feat0, atlas.feat1], axis=-1)
    np.testing.assert_allclose(out.rgb[5, 5], expected_colour(feats[0, 0]), atol=1e-6)
