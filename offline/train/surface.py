"""From a trained density grid to a triangle mesh with a texel patch per triangle.

Stage 2 of nerfhub's CPU training (stage 1 fits a dense grid radiance field, stage 3 trains
texel features and the MLP through the rasterizer, ``offline/render/raster.py``).

**Our deviation from MobileNeRF.** MobileNeRF (Chen et al., CVPR 2023, §3-4; the NeRFHub
paper §4 trains its scenes with MobileNeRF's own code) optimizes a *learnable quad grid*:
one vertex per voxel moved by gradient descent, quads between neighbouring voxels, and
then drops the quads no training ray sees before baking a texture patch per quad. That
optimization needs GPU days. On a CPU we instead

1. run marching cubes (Lorensen & Cline 1987; scikit-image's Lewiner variant) on the
   trained density, before its activation, at a fixed level (``extract_surface``),
2. drop the triangles no training camera sees, MobileNeRF's visibility culling of quads
   (``visible_faces``: every triangle that wins at least one sample of the 2×
   supersampled G-buffer of some training view is kept; a forward scene's pseudo views
   between its photographs count as training views here, ``offline/train/pseudo.py``),
3. give each remaining triangle a **patch** of ``K(K+1)/2`` texels of the feature atlas
   (two triangles per ``K × (K+1)`` block, ``offline/scene/patches.py``), with unshared
   vertices as MobileNeRF's quads have (``texel_atlas``). ``K`` is chosen so that a texel
   covers about one pixel of the training views (``choose_patch``), where MobileNeRF fixes
   a 17×17-texel patch per quad at 800×800.

Opacity is still binary (the atlas' alpha), and view dependence still comes from the MLP.

Grid convention (the field module follows it): ``density[ix, iy, iz]`` is σ at grid node
``(ix, iy, iz)``, which sits at unit coordinate ``(ix, iy, iz) / (R − 1)`` (node-centred);
``space.from_unit`` then ``space.to_world`` give world coordinates (``offline/train/space.py``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from skimage.measure import marching_cubes

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.data.dataset import Frame
from nerfhub.offline.encode.layout import first_corners
from nerfhub.offline.render.raster import rasterize
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.patches import PatchLayout
from nerfhub.offline.train.space import SceneSpace

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
I32 = NDArray[np.int32]
BoolArray = NDArray[np.bool_]

#: a triangle is degenerate when its height is below this fraction of its longest edge
DEGENERATE_RATIO = 1e-6


# -- 1. marching cubes ---------------------------------------------------------------------
def extract_surface(density: NDArray[Any], space: SceneSpace, level: float) -> tuple[F32, I32]:
    """The ``level`` iso-surface of a node-centred density grid, in world coordinates.

    Args:
        density: a grid increasing with the density on the grid nodes, (R, R, R) indexed
            ``[ix, iy, iz]``: σ, or what training interpolates (``FieldResult.log_density``,
            which the build uses: linear between nodes as the trained field is).
        space: the scene space the grid's unit cube spans.
        level: the density the surface passes through.

    Returns:
        ``(vertices, faces)``: (V, 3) float32 world positions and (F, 3) int32 indices into
        them (vertices shared between triangles, none unreferenced). Faces are
        counter-clockwise seen from the low-density side (right-hand normals point out of
        the object). Triangles with (numerically) zero world area — height below
        ``DEGENERATE_RATIO`` × longest edge — or non-finite vertices are dropped.

    Raises:
        InputError: on a malformed grid, or when the level is never crossed (the field is
            empty or full at that level).
    """
    grid = _check_density(density)
    level = float(level)
    if not np.isfinite(level):
        raise InputError(f"surface level must be finite, got {level}")
    lo, hi = float(grid.min()), float(grid.max())
    if not lo < level < hi:
        state = "empty" if hi <= level else "full"
        raise InputError(
            f"the density field is {state} at surface level {level:g}: its values span "
            f"[{lo:g}, {hi:g}], so no surface crosses that level"
        )
    # material reaching the grid's boundary is closed there: one node of "nothing" around
    # the grid, far enough below the level that the crossing lands on the boundary node
    # (fern: the field's density at the box's side walls left 2-7 % of each view's pixels
    # with no surface at all)
    floor = level - 1e6 * max(1.0, hi - level)
    padded = np.pad(grid, 1, mode="constant", constant_values=floor)
    verts_idx, faces, _, _ = marching_cubes(padded, level, allow_degenerate=False)
    unit = np.clip((verts_idx - 1.0) / (np.asarray(grid.shape, dtype=np.float64) - 1.0), 0.0, 1.0)
    world = space.to_world(space.from_unit(unit)).astype(np.float32)
    faces = _outward(np.asarray(faces, dtype=np.int32), space)
    keep = _well_formed(world, faces)
    if not keep.any():
        raise InputError(
            f"the surface at level {level:g} has no triangle of non-zero area in world space"
        )
    return _compact(world, faces[keep])


def _check_density(density: NDArray[Any]) -> F32:
    grid = np.asarray(density)
    if grid.ndim != 3 or min(grid.shape) < 2:
        raise InputError(f"density grid must be (R, R, R) with R >= 2, got shape {grid.shape}")
    if not np.issubdtype(grid.dtype, np.floating) and not np.issubdtype(grid.dtype, np.integer):
        raise InputError(f"density grid must be numeric, got {grid.dtype}")
    grid = np.ascontiguousarray(grid, dtype=np.float32)
    if not np.all(np.isfinite(grid)):
        raise InputError("density grid contains NaN or infinite values")
    return grid


def _outward(faces: I32, space: SceneSpace) -> I32:
    """Reorder each triangle so its right-hand normal points down the density gradient.

    scikit-image orders triangles with the right-hand normal pointing *up* the gradient
    (into the object) in index space. The box map is a positive scaling, so it keeps that
    handedness and we reverse the triangles; the NDC map's Jacobian determinant is
    negative (``x', y'`` grow with ``x, y`` while ``z' = 1 + 2n/z`` falls as ``z`` grows
    towards 0⁻), which already reverses it.
    """
    if space.kind == "ndc":
        return faces
    return np.ascontiguousarray(faces[:, ::-1])


def _well_formed(vertices: F32, faces: I32) -> BoolArray:
    """Triangles with finite vertices and non-zero world area (height ≥ ratio × edge)."""
    tri = vertices.astype(np.float64)[faces]  # (F, 3, 3)
    finite = np.all(np.isfinite(tri), axis=(1, 2))
    tri = np.where(finite[:, None, None], tri, 0.0)
    edges = tri[:, [1, 2, 0]] - tri  # (F, 3, 3)
    twice_area = np.linalg.norm(np.cross(edges[:, 0], -edges[:, 2]), axis=1)
    longest_sq = np.max(np.einsum("fkc,fkc->fk", edges, edges), axis=1)
    return finite & (twice_area > DEGENERATE_RATIO * longest_sq)


def _compact(vertices: F32, faces: I32) -> tuple[F32, I32]:
    """Drop unreferenced vertices and renumber the faces."""
    used, inverse = np.unique(faces, return_inverse=True)
    return (
        np.ascontiguousarray(vertices[used], dtype=np.float32),
        inverse.reshape(faces.shape).astype(np.int32),
    )


# -- 2. visibility culling -----------------------------------------------------------------
def visible_faces(
    vertices: NDArray[Any],
    faces: NDArray[Any],
    cameras: Iterable[Camera | Frame],
    supersample: int = 2,
) -> BoolArray:
    """Which triangles win at least one G-buffer sample of at least one camera.

    MobileNeRF (§3, stage 3) deletes the quads no training ray hits; we keep exactly the
    triangles that reach the training views' 2× supersampled G-buffers when every
    triangle is opaque (the renderer's own rasterizer and depth test, so visibility is
    what stage 3's training will see). Cameras are rasterized one at a time.

    Args:
        vertices: (V, 3) world positions.
        faces: (F, 3) vertex indices.
        cameras: the training cameras (or frames, whose camera is used).
        supersample: G-buffer samples per pixel side (the viewer uses 2).

    Returns:
        (F,) bool, True for the triangles some camera sees.
    """
    return visible_area(vertices, faces, cameras, supersample) > 0


def visible_area(
    vertices: NDArray[Any],
    faces: NDArray[Any],
    cameras: Iterable[Camera | Frame],
    supersample: int = 2,
) -> F64:
    """(F,) each triangle's largest visible area over the cameras, in image pixels²: the
    G-buffer samples it wins in its best view over ``supersample²`` (0: never seen).
    ``visible_faces`` is where this is positive; ``choose_patch`` sizes texels from it."""
    if int(supersample) != supersample or supersample < 1:
        raise InputError(f"supersample must be a positive integer, got {supersample}")
    v, f = _check_triangles(vertices, faces)
    mesh = Mesh(v, np.full((v.shape[0], 2), 0.5, np.float32), f)
    opaque = np.ones((1, 1), dtype=np.bool_)
    best = np.zeros(mesh.n_faces, dtype=np.int64)
    for cam in cameras:
        camera = cam.camera if isinstance(cam, Frame) else cam
        won = rasterize(mesh, camera.scaled(int(supersample)), opaque).face
        np.maximum(best, np.bincount(won[won >= 0], minlength=mesh.n_faces), out=best)
    return best / float(supersample) ** 2


def choose_patch(areas: NDArray[Any], density: float) -> int:
    """Texels along a triangle's side so that a texel covers about ``1 / density`` image
    pixels of the median triangle in its best training view.

    A patch of ``K`` texels puts a triangle's legs ``L = K − 3/4`` texels long
    (``offline/scene/patches.py``), its area ``L²/2`` texels; matching that to ``density²``
    times the median visible area ``A`` (px²) gives ``K = round(density·√(2A) + 3/4)``,
    at least 1.
    """
    if not density > 0:
        raise InputError(f"texel_density must be > 0, got {density}")
    seen = np.asarray(areas, np.float64)
    seen = seen[seen > 0]
    if not seen.size:
        return 1
    return max(1, round(density * float(np.sqrt(2.0 * np.median(seen))) + 0.75))


def _check_triangles(vertices: NDArray[Any], faces: NDArray[Any]) -> tuple[F32, I32]:
    v = np.asarray(vertices, dtype=np.float32)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(f"vertices must be (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise InputError(f"faces must be integer (F, 3), got {f.dtype} {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
        raise InputError(f"faces index vertices outside 0..{v.shape[0] - 1}")
    return v, f.astype(np.int32)


# -- 3. the atlas --------------------------------------------------------------------------
@dataclass(frozen=True)
class TexelMesh:
    """Unshared-vertex triangles, each owning a ``patch``-texel patch of the atlas
    (``offline/scene/patches.py``: triangle ``t`` in block ``t // 2``; with ``patch = 1``
    texel ``t``, row ``t // atlas_width``, column ``t % atlas_width``)."""

    mesh: Mesh
    atlas_width: int
    atlas_height: int
    #: texels along a triangle's side (``PatchLayout.patch``); 1 = one texel per triangle
    patch: int = 1

    def __post_init__(self) -> None:
        if self.atlas_width < 1 or self.atlas_height < 1:
            raise InputError(
                f"atlas must be at least 1×1, got {self.atlas_width}×{self.atlas_height}"
            )
        self.layout  # noqa: B018 - validates that the triangles fit

    @property
    def layout(self) -> PatchLayout:
        return PatchLayout(self.mesh.n_faces, self.patch, self.atlas_width, self.atlas_height)

    @property
    def n_texels(self) -> int:
        """All texels of the atlas, used or not: ``atlas_width × atlas_height``."""
        return self.atlas_width * self.atlas_height

    @property
    def used(self) -> BoolArray:
        """(atlas_height, atlas_width) bool: True for the texels owned by a triangle."""
        return self.layout.used()

    def texels_of_faces(self) -> NDArray[np.int64]:
        """(F, K(K+1)/2) flat texels of each triangle (``PatchLayout.texels_of_faces``)."""
        return self.layout.texels_of_faces()


def texel_atlas(vertices: NDArray[Any], faces: NDArray[Any], patch: int = 1) -> TexelMesh:
    """Unshare the vertices (3 per triangle, like MobileNeRF's quads) and give each
    triangle its patch: vertex ``i`` of triangle ``t`` gets corner ``P_i`` of its half of
    block ``t // 2`` (``PatchLayout.corner_uvs``).

    Raises:
        PatchError: when the atlas would exceed ``patches.MAX_ATLAS_SIDE`` (the message
            names the largest patch that fits).
    """
    v, f = _check_triangles(vertices, faces)
    n = int(f.shape[0])
    layout = PatchLayout.for_faces(n, patch)
    mesh = Mesh(
        vertices=v[f].reshape(-1, 3),
        uvs=layout.corner_uvs().reshape(-1, 2),
        faces=np.arange(3 * n, dtype=np.int32).reshape(n, 3),
    )
    return TexelMesh(mesh=mesh, atlas_width=layout.width, atlas_height=layout.height, patch=patch)


def texel_neighbours(surface: TexelMesh) -> NDArray[np.int32]:
    """Pairs of neighbouring texels, (E, 2) flat texel indices, for the smoothness prior.

    Within a patch, texels side by side in the atlas are paired. Across triangles: the
    un-shared vertices are merged back by exact position (they are copies), every edge is
    keyed by its two merged vertex ids, and two triangles with a common key pair the texels
    each samples at the same ``K`` points along that edge (with one texel per triangle:
    the two triangles' texels).
    """
    mesh, layout = surface.mesh, surface.layout
    k = layout.patch
    _, merged = np.unique(mesh.vertices, axis=0, return_inverse=True)
    f = merged.reshape(-1)[mesh.faces]  # (F, 3) merged vertex ids
    slots = np.array([[0, 1], [1, 2], [2, 0]])
    ends = f[:, slots].reshape(-1, 2)  # (3F, 2) vertex ids of each edge
    slot = np.tile(slots, (mesh.n_faces, 1))
    face = np.repeat(np.arange(mesh.n_faces), 3)
    swap = ends[:, 0] > ends[:, 1]
    ends[swap] = ends[swap][:, ::-1]
    slot[swap] = slot[swap][:, ::-1]
    key = ends[:, 0].astype(np.int64) * (int(merged.max()) + 1) + ends[:, 1]
    order = np.argsort(key, kind="stable")
    key, face, slot = key[order], face[order], slot[order]
    same = np.flatnonzero(key[1:] == key[:-1])  # consecutive equal keys: a shared edge
    same = same[face[same] != face[same + 1]]
    pairs = []
    for t in (np.arange(k) + 0.5) / k:  # K points along each shared edge, same on both sides
        sides = []
        for at in (same, same + 1):
            bary = np.zeros((len(at), 3))
            rows = np.arange(len(at))
            bary[rows, slot[at, 0]] = 1.0 - t
            bary[rows, slot[at, 1]] = t
            sides.append(layout.texel_at(face[at], bary))
        pairs.append(np.stack(sides, axis=1))
    if k > 1:  # side by side within each patch
        texels = layout.texels_of_faces()
        c, r = layout.local_texels(False)
        index = {(int(ci), int(ri)): j for j, (ci, ri) in enumerate(zip(c, r, strict=True))}
        local = [
            (j, index[nb])
            for (ci, ri), j in index.items()
            for nb in ((ci + 1, ri), (ci, ri + 1))
            if nb in index
        ]
        ja, jb = np.array(local).T
        pairs.append(np.stack([texels[:, ja].reshape(-1), texels[:, jb].reshape(-1)], axis=1))
    out = np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)
    out = out[out[:, 0] != out[:, 1]]
    return np.unique(np.sort(out, axis=1), axis=0).astype(np.int32)


# -- 4. the whole stage --------------------------------------------------------------------
#: NDC depth of the backdrop of forward-facing scenes (z' = 0.95 is ~40× the near plane)
BACKDROP_NDC_Z = 0.95
#: the backdrop's half-width and half-height as multiples of the box's: a training or test
#: camera turned from the reference pose sees past the box's sides (fern: white holes
#: along the right edge of its views with the backdrop at the box's own size)
BACKDROP_SPAN = 2.0


def with_backdrop(vertices: F32, faces: I32, space: SceneSpace, resolution: int) -> tuple[F32, I32]:
    """Append a far, fronto-parallel grid of triangles spanning the NDC box (forward scenes).

    A photograph has something behind every pixel, but the density of distant background
    is weak and patchy, so its iso-surface has holes. The backdrop — a plane at NDC depth
    ``BACKDROP_NDC_Z`` (a plane in world space too: NDC maps planes to planes), triangulated
    at the grid's resolution — sits behind every extracted surface: the depth test lets it
    show only through those holes, where texel training paints the distant background.
    Triangles no training camera sees are culled like every other.
    """
    n = max(2, round(resolution * BACKDROP_SPAN))
    mid = [(space.lo[a] + space.hi[a]) / 2 for a in (0, 1)]
    half = [(space.hi[a] - space.lo[a]) / 2 * BACKDROP_SPAN for a in (0, 1)]
    xs = np.linspace(mid[0] - half[0], mid[0] + half[0], n)
    ys = np.linspace(mid[1] - half[1], mid[1] + half[1], n)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    grid = np.stack([gx, gy, np.full_like(gx, BACKDROP_NDC_Z)], -1).reshape(-1, 3)
    world = space.to_world(grid).astype(np.float32)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    quads = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    )
    base = vertices.shape[0]
    return (
        np.concatenate([vertices, world]).astype(np.float32),
        np.concatenate([faces, quads + base]).astype(np.int32),
    )


def build_surface(
    density: NDArray[Any],
    space: SceneSpace,
    level: float,
    cameras: Iterable[Camera | Frame],
    supersample: int = 2,
    min_faces: int = 1,
    patch: int | None = 1,
    texel_density: float = 1.0,
) -> TexelMesh:
    """Marching cubes → keep the triangles the training cameras see → a patch each.

    ``patch`` None: chosen so a texel covers about ``1 / texel_density`` pixels of the
    training views (``choose_patch``).

    Raises:
        InputError: when the field has no surface at ``level``, or fewer than ``min_faces``
            triangles are seen by any training camera; ``PatchError`` when the patches do
            not fit the atlas limit.
    """
    vertices, faces = extract_surface(density, space, level)
    if space.kind == "ndc":
        vertices, faces = with_backdrop(vertices, faces, space, density.shape[0])
    areas = visible_area(vertices, faces, cameras, supersample)
    seen = areas > 0
    n_seen = int(seen.sum())
    if n_seen == 0:
        raise InputError(
            f"no surface seen by any training camera (0 of {faces.shape[0]} triangles); "
            "the field may be empty — check the poses/bounds"
        )
    if n_seen < min_faces:
        raise InputError(
            f"only {n_seen} of {faces.shape[0]} surface triangles are seen by the training "
            f"cameras, fewer than the {min_faces} required — check the poses/bounds"
        )
    k = choose_patch(areas, texel_density) if patch is None else patch
    kept = faces[seen]
    if k > 1:  # trained from the corner implicit texel addressing's decoder starts at
        kept = first_corners(vertices, kept).astype(np.int32)
    return texel_atlas(vertices, kept, k)
