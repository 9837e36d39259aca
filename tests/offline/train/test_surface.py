"""Density grid → mesh → one-texel-per-triangle atlas, on analytic spheres."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.data.dataset import Frame
from nerfhub.offline.render.raster import rasterize
from nerfhub.offline.render.reference import SceneRenderer
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.mlp import MLPWeights
from nerfhub.offline.scene.patches import atlas_shape
from nerfhub.offline.train.space import SceneSpace
from nerfhub.offline.train.surface import (
    TexelMesh,
    build_surface,
    extract_surface,
    texel_atlas,
    visible_faces,
)

N = 32
RADIUS = 0.8
LEVEL = 1.0  # σ = 50 (0.8 − r) crosses 1 at r = 0.78


def node_coords(n: int = N) -> np.ndarray:
    """(n, n, n, 3) unit coordinates of the grid nodes (node-centred: i / (n − 1))."""
    g = np.linspace(0.0, 1.0, n)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1)


def sphere_density(space: SceneSpace, n: int = N) -> np.ndarray:
    """σ = 50 · max(0, 0.8 − |x|) with x the *space* coordinate of each node."""
    r = np.linalg.norm(space.from_unit(node_coords(n)), axis=-1)
    return (50.0 * np.maximum(0.0, RADIUS - r)).astype(np.float32)


def voxel(space: SceneSpace, n: int = N) -> float:
    return float((space.hi[0] - space.lo[0]) / (n - 1))


def camera_at(eye: np.ndarray, target: np.ndarray, size: int = 96, focal: float = 120.0) -> Camera:
    return Camera(size, size, focal, focal, size / 2, size / 2, look_at(eye, target))


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices.astype(np.float64)[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


@pytest.fixture(scope="module")
def sphere() -> tuple[np.ndarray, np.ndarray]:
    return extract_surface(sphere_density(SceneSpace.box(1.0)), SceneSpace.box(1.0), LEVEL)


# -- extraction ----------------------------------------------------------------------------
def test_sphere_is_closed_and_at_its_radius(sphere: tuple[np.ndarray, np.ndarray]) -> None:
    vertices, faces = sphere
    assert vertices.dtype == np.float32
    assert faces.dtype == np.int32
    assert vertices.shape[1] == 3
    assert faces.shape[1] == 3
    radius = np.linalg.norm(vertices, axis=1)
    h = voxel(SceneSpace.box(1.0))
    assert abs(radius.mean() - RADIUS) < h
    assert np.all(np.abs(radius - (RADIUS - LEVEL / 50.0)) < h)
    tm = trimesh.Trimesh(vertices, faces, process=False)
    assert tm.is_watertight
    assert tm.is_winding_consistent
    assert len(np.unique(faces)) == len(vertices)  # no unreferenced vertex


def test_faces_are_counter_clockwise_seen_from_outside(
    sphere: tuple[np.ndarray, np.ndarray],
) -> None:
    vertices, faces = sphere
    outward = np.einsum("fc,fc->f", face_normals(vertices, faces), vertices[faces].mean(axis=1))
    assert np.all(outward > 0)


def test_no_degenerate_triangles(sphere: tuple[np.ndarray, np.ndarray]) -> None:
    vertices, faces = sphere
    assert np.all(np.linalg.norm(face_normals(vertices, faces), axis=1) > 0)


def test_box_bound_scales_the_vertices(sphere: tuple[np.ndarray, np.ndarray]) -> None:
    density = sphere_density(SceneSpace.box(1.0))
    vertices, faces = extract_surface(density, SceneSpace.box(1.5), LEVEL)
    np.testing.assert_array_equal(faces, sphere[1])
    np.testing.assert_allclose(vertices, 1.5 * sphere[0], rtol=1e-6, atol=1e-6)


def test_node_centred_grid_puts_a_plane_on_its_node() -> None:
    # σ rises along x; the level is crossed exactly at node ix = 5 → unit 5/9
    density = np.broadcast_to(np.arange(10, dtype=np.float32)[:, None, None], (10, 4, 4))
    vertices, _faces = extract_surface(density, SceneSpace.box(1.0), 5.0)
    plane = -1.0 + 2.0 * 5.0 / 9.0
    assert vertices[:, 0].min() == pytest.approx(plane, abs=1e-6)
    # every other vertex lies on the box where the material is cut off (closed below)
    inner = np.abs(vertices[:, 0] - plane) > 1e-6
    on_box = np.isclose(np.abs(vertices[inner]), 1.0, atol=1e-6).any(axis=1)
    assert inner.any()
    assert on_box.all()


def _open_edges(vertices: np.ndarray, faces: np.ndarray) -> int:
    """Edges (between vertex positions) used by one triangle only."""
    _, merged = np.unique(vertices.round(6), axis=0, return_inverse=True)
    f = merged.reshape(-1)[faces]
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int((counts == 1).sum())


def test_material_at_the_grid_boundary_is_closed_there() -> None:
    # a ball cut by the box: the field's density reaches the grid's faces (fern's side
    # walls), and marching cubes alone would leave the cut open, a hole in every view
    space = SceneSpace.box(1.0)
    s = space.from_unit(node_coords())
    density = (50.0 * np.maximum(0.0, 1.3 - np.linalg.norm(s, axis=-1))).astype(np.float32)
    vertices, faces = extract_surface(density, space, LEVEL)
    assert _open_edges(vertices, faces) == 0
    assert np.isclose(np.abs(vertices), 1.0, atol=1e-6).any(axis=1).sum() > 0
    assert np.all(np.abs(vertices) <= 1.0 + 1e-6)


def ndc_space() -> SceneSpace:
    return SceneSpace.ndc(fx=40.0, fy=30.0, width=64.0, height=48.0)


def test_ndc_space_round_trips() -> None:
    space = ndc_space()
    rng = np.random.default_rng(0)
    p = np.stack(
        [rng.uniform(-2, 2, 200), rng.uniform(-2, 2, 200), rng.uniform(-30, -1, 200)], axis=1
    )
    np.testing.assert_allclose(space.to_world(space.to_space(p)), p, rtol=1e-9, atol=1e-9)


def test_ndc_extraction_is_in_front_of_the_camera_and_outward() -> None:
    space = ndc_space()
    # a ball of radius 0.4 around the NDC point (0, 0, 0) = world depth z = −2 n
    s = space.from_unit(node_coords())
    density = (50.0 * np.maximum(0.0, 0.4 - np.linalg.norm(s, axis=-1))).astype(np.float32)
    vertices, faces = extract_surface(density, space, LEVEL)
    assert np.all(vertices[:, 2] < 0)
    np.testing.assert_allclose(
        np.linalg.norm(space.to_space(vertices.astype(np.float64)), axis=1),
        0.4 - LEVEL / 50.0,
        atol=voxel(space),
    )
    # the world shape is convex (a projective image of a ball): normals point away from it
    centre = vertices.astype(np.float64).mean(axis=0)
    away = vertices[faces].mean(axis=1) - centre
    assert np.all(np.einsum("fc,fc->f", face_normals(vertices, faces), away) > 0)


@pytest.mark.parametrize(
    ("density", "state", "range_text"),
    [
        (np.zeros((8, 8, 8), np.float32), "empty", "[0, 0]"),
        (np.full((8, 8, 8), 7.0, np.float32), "full", "[7, 7]"),
        (np.linspace(0, 0.5, 512, dtype=np.float32).reshape(8, 8, 8), "empty", "[0, 0.5]"),
    ],
)
def test_uncrossed_level_raises_with_the_density_range(
    density: np.ndarray, state: str, range_text: str
) -> None:
    with pytest.raises(InputError, match=state) as info:
        extract_surface(density, SceneSpace.box(), LEVEL)
    assert range_text in str(info.value)


@pytest.mark.parametrize(
    "density",
    [np.zeros((8, 8), np.float32), np.zeros((1, 8, 8), np.float32), np.full((4, 4, 4), np.nan)],
)
def test_malformed_grid_raises(density: np.ndarray) -> None:
    with pytest.raises(InputError):
        extract_surface(density, SceneSpace.box(), LEVEL)


# -- visibility ----------------------------------------------------------------------------
def test_one_camera_sees_about_the_front_half(sphere: tuple[np.ndarray, np.ndarray]) -> None:
    vertices, faces = sphere
    eye = np.array([0.0, -4.0, 0.0])
    # 2× supersampled, the sphere is ~190 samples across: most triangles win a sample
    seen = visible_faces(vertices, faces, [camera_at(eye, np.zeros(3), size=192, focal=240.0)])
    assert seen.shape == (faces.shape[0],)
    assert seen.dtype == np.bool_
    assert 0.3 < seen.mean() < 0.7
    # the cap seen from distance d covers (1 − r/d) / 2 of the sphere's area
    r = RADIUS - LEVEL / 50.0
    assert abs(seen.mean() - (1 - r / 4.0) / 2) < 0.05
    # every seen triangle faces the camera (the front cap), none of the far side
    towards = np.einsum("fc,c->f", face_normals(vertices, faces), eye)
    assert np.all(towards[seen] > 0)


def test_camera_looking_away_sees_nothing(sphere: tuple[np.ndarray, np.ndarray]) -> None:
    vertices, faces = sphere
    eye = np.array([0.0, -4.0, 0.0])
    assert not visible_faces(vertices, faces, [camera_at(eye, 2 * eye)]).any()


def test_visibility_is_the_union_over_cameras_and_takes_frames(
    sphere: tuple[np.ndarray, np.ndarray],
) -> None:
    vertices, faces = sphere
    front = camera_at(np.array([0.0, -4.0, 0.0]), np.zeros(3))
    back = camera_at(np.array([0.0, 4.0, 0.0]), np.zeros(3))
    a = visible_faces(vertices, faces, [front])
    b = visible_faces(vertices, faces, [Frame("train", 1, "b.png", back)])
    both = visible_faces(vertices, faces, iter([front, back]))
    np.testing.assert_array_equal(both, a | b)


def test_bad_supersample_raises(sphere: tuple[np.ndarray, np.ndarray]) -> None:
    with pytest.raises(InputError, match="supersample"):
        visible_faces(*sphere, [], supersample=0)


# -- atlas -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("n_faces", "size"),
    [(1, (4, 4)), (16, (4, 4)), (17, (8, 4)), (100, (12, 12)), (5516, (76, 76))],
)
def test_one_texel_atlas_size(n_faces: int, size: tuple[int, int]) -> None:
    assert atlas_shape(n_faces, 1) == size


def test_texel_atlas_gives_each_triangle_its_own_texel(
    sphere: tuple[np.ndarray, np.ndarray],
) -> None:
    vertices, faces = sphere
    tm = texel_atlas(vertices, faces)
    n = faces.shape[0]
    mesh, wa, ha = tm.mesh, tm.atlas_width, tm.atlas_height
    assert mesh.n_vertices == 3 * n
    assert mesh.n_faces == n
    np.testing.assert_array_equal(mesh.vertices[mesh.faces], vertices[faces])
    assert wa % 4 == 0
    assert ha % 4 == 0
    assert wa * ha >= n
    assert tm.n_texels == wa * ha
    uv = mesh.uvs[mesh.faces]  # (F, 3, 2)
    assert np.all(uv == uv[:, :1])
    col = np.floor(uv[:, 0, 0] * wa).astype(int)
    row = np.floor((1.0 - uv[:, 0, 1]) * ha).astype(int)
    texel = row * wa + col
    np.testing.assert_array_equal(texel, tm.texels_of_faces()[:, 0])
    assert len(np.unique(texel)) == n
    assert tm.used.shape == (ha, wa)
    assert tm.used.sum() == n
    assert np.all(tm.used.reshape(-1)[texel])


def test_texel_atlas_rejects_bad_triangles() -> None:
    v = np.zeros((3, 3), np.float32)
    with pytest.raises(InputError):
        texel_atlas(v, np.zeros((0, 3), np.int32))
    with pytest.raises(InputError):
        texel_atlas(v, np.array([[0, 1, 3]]))
    with pytest.raises(InputError):
        TexelMesh(texel_atlas(v, np.array([[0, 1, 2]] * 20)).mesh, 4, 4)


# -- the whole stage, through the renderer ---------------------------------------------------
def test_build_surface_renders_the_sphere_silhouette() -> None:
    space = SceneSpace.box(1.0)
    cameras = [
        camera_at(4.0 * np.array([np.cos(a), np.sin(a), 0.3]), np.zeros(3))
        for a in np.linspace(0, 2 * np.pi, 4, endpoint=False)
    ]
    tm = build_surface(sphere_density(space), space, LEVEL, cameras)
    _, full = extract_surface(sphere_density(space), space, LEVEL)
    assert 0.5 * full.shape[0] < tm.mesh.n_faces <= full.shape[0]
    rng = np.random.default_rng(0)
    feats = rng.uniform(0.05, 1.0, (tm.atlas_height, tm.atlas_width, 8))
    atlas = FeatureAtlas.from_float(feats, tm.used)
    renderer = SceneRenderer(tm.mesh, atlas, MLPWeights.random(16))
    cam = cameras[0]
    out = renderer.render(cam)
    mid = cam.height // 2
    assert out.coverage[mid, mid] == 1.0
    assert out.coverage[mid - 1, mid - 1] == 1.0
    assert out.coverage[0, 0] == 0.0
    assert out.coverage[-1, -1] == 0.0
    # projected radius ≈ f · r / sqrt(d² − r²) pixels: the covered area matches the disc
    d = np.linalg.norm(cam.origin)
    r = RADIUS - LEVEL / 50.0
    disc = np.pi * (cam.fx * r / np.sqrt(d**2 - r**2)) ** 2
    assert abs(out.coverage.sum() - disc) < 0.1 * disc
    # every covered sample reads the texel of the triangle that won it
    frags = rasterize(tm.mesh, cam.scaled(2), tm.used)
    hit = frags.face >= 0
    np.testing.assert_array_equal(frags.texel[hit], tm.texels_of_faces()[:, 0][frags.face[hit]])


def test_build_surface_without_a_seen_triangle_raises() -> None:
    space = SceneSpace.box(1.0)
    eye = np.array([0.0, -4.0, 0.0])
    with pytest.raises(InputError, match="no surface seen by any training camera"):
        build_surface(sphere_density(space), space, LEVEL, [camera_at(eye, 2 * eye)])
    with pytest.raises(InputError, match="fewer than"):
        build_surface(
            sphere_density(space), space, LEVEL, [camera_at(-eye, np.zeros(3))], min_faces=10**6
        )


def test_texel_neighbours_pair_the_triangles_sharing_an_edge() -> None:
    from nerfhub.offline.train.surface import texel_neighbours

    # two triangles sharing the edge (1, 2), plus a third touching only vertex 2
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [5, 5, 0], [6, 5, 0]], np.float32)
    faces = np.array([[0, 1, 2], [1, 3, 2], [2, 4, 5]])
    surface = texel_atlas(verts, faces)
    pairs = texel_neighbours(surface)
    assert sorted(map(tuple, np.sort(pairs, axis=1).tolist())) == [(0, 1)]


@pytest.mark.parametrize("patch", [2, 3, 5])
def test_patches_give_each_triangle_its_own_texels_and_neighbours(patch: int) -> None:
    from nerfhub.offline.data.camera import Camera, look_at
    from nerfhub.offline.render.reference import SceneRenderer
    from nerfhub.offline.scene.atlas import FeatureAtlas
    from nerfhub.offline.scene.mlp import MLPWeights
    from nerfhub.offline.scene.patches import texels_per_triangle
    from nerfhub.offline.train.surface import texel_neighbours

    verts = np.array([[-1, -1, 0], [1, -1, 0], [-1, 1, 0], [1, 1, 0]], np.float32)
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    surface = texel_atlas(verts, faces, patch=patch)
    assert surface.patch == patch
    texels = surface.texels_of_faces()
    n = texels_per_triangle(patch)
    assert texels.shape == (2, n)
    assert len(np.unique(texels)) == 2 * n
    assert surface.used.sum() == 2 * n
    # rendering head-on samples every texel of both patches and nothing else
    feats = np.zeros((surface.atlas_height, surface.atlas_width, 8))
    atlas = FeatureAtlas.from_float(feats, surface.used)
    cam = Camera(
        64, 64, 32, 32, 32, 32, look_at(np.array([0, 0, 2.0]), np.zeros(3), np.array([0, 1.0, 0]))
    )
    frags = SceneRenderer(surface.mesh, atlas, MLPWeights.random(16)).fragments(cam)
    for t in (0, 1):
        seen = frags.texel[frags.face == t]
        assert set(np.unique(seen).tolist()) == set(texels[t].tolist())
    pairs = set(map(tuple, np.sort(texel_neighbours(surface), axis=1).tolist()))
    # within a patch: side by side; across the shared edge (vertices 1 and 2): the texels
    # both triangles sample at the same point of it
    assert (min(texels[0, 0], texels[0, 1]), max(texels[0, 0], texels[0, 1])) in pairs
    t = 0.5 / patch  # where along the edge the pairs are taken
    a = int(surface.layout.texel_at(np.array([0]), np.array([[0.0, 1 - t, t]]))[0])
    b = int(surface.layout.texel_at(np.array([1]), np.array([[1 - t, 0.0, t]]))[0])
    assert a != b
    assert (min(a, b), max(a, b)) in pairs
    assert all(x != y for x, y in pairs)


def test_the_patch_follows_the_texel_density() -> None:
    from nerfhub.offline.train.surface import choose_patch

    areas = np.array([0.0, 2.0, 2.0, 2.0, 50.0])  # px² in each triangle's best view
    assert choose_patch(areas, 1.0) == 3  # legs of √(2·2) = 2 texels: K = 2 + 3/4 → 3
    assert choose_patch(areas, 0.25) == 1
    assert choose_patch(areas, 2.0) == 5
    assert choose_patch(np.zeros(3), 1.0) == 1
    with pytest.raises(InputError, match="texel_density"):
        choose_patch(areas, 0.0)


def test_forward_scenes_get_a_far_backdrop_behind_everything() -> None:
    from nerfhub.offline.train.surface import BACKDROP_NDC_Z, BACKDROP_SPAN, with_backdrop

    space = SceneSpace.ndc(fx=50.0, fy=50.0, width=64.0, height=48.0)
    v0 = np.array([[0.0, 0.0, -2.0], [0.1, 0.0, -2.0], [0.0, 0.1, -2.0]], np.float32)
    f0 = np.array([[0, 1, 2]], np.int32)
    v, f = with_backdrop(v0, f0, space, 5)
    n = round(5 * BACKDROP_SPAN)  # the grid's spacing, over the wider span
    assert f.shape == (1 + 2 * (n - 1) ** 2, 3)
    np.testing.assert_array_equal(f[0], f0[0])
    back = v[3:]
    ndc = space.to_space(back)
    np.testing.assert_allclose(ndc[:, 2], BACKDROP_NDC_Z, atol=1e-5)
    assert np.all(back[:, 2] < -2.0)  # behind the scene's geometry
    # wider than the box: cameras turned from the reference pose see past its sides
    for axis in (0, 1):
        np.testing.assert_allclose(ndc[:, axis].max(), BACKDROP_SPAN * space.hi[axis], atol=1e-5)
        np.testing.assert_allclose(ndc[:, axis].min(), BACKDROP_SPAN * space.lo[axis], atol=1e-5)


def test_patches_beyond_the_texture_limit_stop_with_the_largest_that_fits() -> None:
    from nerfhub.offline.scene.patches import PatchError, largest_patch

    rng = np.random.default_rng(0)
    n = 200_000
    verts = rng.standard_normal((3 * n, 3)).astype(np.float32)
    faces = np.arange(3 * n).reshape(n, 3)
    best = largest_patch(n)
    with pytest.raises(PatchError, match=f"the largest that fits is {best}"):
        texel_atlas(verts, faces, patch=best + 1)
    assert texel_atlas(verts[:30], faces[:10], patch=best + 1).patch == best + 1


def test_the_texel_density_sizes_the_patches_from_the_training_views() -> None:
    space = SceneSpace.box(1.0)
    views = [
        camera_at(4.0 * np.array([np.cos(a), np.sin(a), 0.3]), np.zeros(3))
        for a in np.linspace(0, 2 * np.pi, 4, endpoint=False)
    ]
    density = sphere_density(space)
    surfaces = {
        (scale, d): build_surface(
            density, space, LEVEL, [c.scaled(scale) for c in views], patch=None, texel_density=d
        )
        for scale, d in ((1, 1.0), (1, 3.0), (4, 1.0))
    }
    base, denser, finer_views = surfaces[(1, 1.0)], surfaces[(1, 3.0)], surfaces[(4, 1.0)]
    assert denser.patch > base.patch
    assert finer_views.patch > base.patch  # 4× the pixels per side: larger patches
    for tm in (denser, finer_views):
        assert tm.atlas_width * tm.atlas_height > base.atlas_width * base.atlas_height
        assert tm.used.sum() == tm.mesh.n_faces * tm.patch * (tm.patch + 1) // 2
