"""From a trained density grid to a triangle mesh with a one-texel-per-triangle atlas.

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
3. give each remaining triangle **one texel** of the feature atlas, with unshared vertices
   as MobileNeRF's quads have (``texel_atlas``).

So texture detail equals triangle size: about one image pixel at the default preset's grid
resolution, instead of MobileNeRF's 17×17-texel patch per quad. Opacity is still binary
(the atlas' alpha), and view dependence still comes from the MLP.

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
from nerfhub.offline.render.raster import rasterize
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.train.space import SceneSpace

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
I32 = NDArray[np.int32]
BoolArray = NDArray[np.bool_]

ATLAS_MULTIPLE = 4  # atlas sides are multiples of 4 (texture upload alignment)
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
    if int(supersample) != supersample or supersample < 1:
        raise InputError(f"supersample must be a positive integer, got {supersample}")
    v, f = _check_triangles(vertices, faces)
    mesh = Mesh(v, np.full((v.shape[0], 2), 0.5, np.float32), f)
    opaque = np.ones((1, 1), dtype=np.bool_)
    seen = np.zeros(mesh.n_faces, dtype=np.bool_)
    for cam in cameras:
        camera = cam.camera if isinstance(cam, Frame) else cam
        won = rasterize(mesh, camera.scaled(int(supersample)), opaque).face
        seen[won[won >= 0]] = True
    return seen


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
    """Unshared-vertex triangles, triangle ``t`` owning texel ``t`` of the atlas.

    Texel ``t`` is at row ``t // atlas_width``, column ``t % atlas_width`` (row 0 at the
    top, ``offline/scene/atlas.py``'s convention); the texels past the last triangle are unused.
    """

    mesh: Mesh
    atlas_width: int
    atlas_height: int
    #: texels per triangle side: 1 = one texel per triangle; 2 = a 2×2 block per triangle,
    #: its three corners UV-mapped to three of the texels (the fourth is a spare), so the
    #: features vary across the triangle (``texel_atlas``)
    cell: int = 1

    def __post_init__(self) -> None:
        if self.atlas_width < 1 or self.atlas_height < 1:
            raise InputError(
                f"atlas must be at least 1×1, got {self.atlas_width}×{self.atlas_height}"
            )
        if self.cell not in (1, 2):
            raise InputError(f"texels per triangle side must be 1 or 2, got {self.cell}")
        if self.cell == 2:
            cols = self.atlas_width // 2
            if self.mesh.n_faces > cols * (self.atlas_height // 2):
                raise InputError(
                    f"{self.mesh.n_faces} triangles do not fit a "
                    f"{self.atlas_width}×{self.atlas_height} atlas (2×2 texels each)"
                )
        elif self.mesh.n_faces > self.n_texels:
            raise InputError(
                f"{self.mesh.n_faces} triangles do not fit a "
                f"{self.atlas_width}×{self.atlas_height} atlas (one texel each)"
            )

    @property
    def n_texels(self) -> int:
        """All texels of the atlas, used or not: ``atlas_width × atlas_height``."""
        return self.atlas_width * self.atlas_height

    @property
    def used(self) -> BoolArray:
        """(atlas_height, atlas_width) bool: True for the texels owned by a triangle."""
        flat = np.zeros(self.n_texels, dtype=np.bool_)
        flat[self.texels_of_faces().reshape(-1)] = True
        return flat.reshape(self.atlas_height, self.atlas_width)

    def texel_of_face(self) -> NDArray[np.int64]:
        """(F,) flat texel index ``row · atlas_width + col`` of each triangle's first texel
        (with one texel per triangle: ``arange(F)``)."""
        return self.texels_of_faces()[:, 0]

    def texels_of_faces(self) -> NDArray[np.int64]:
        """(F, cell²) flat texels of each triangle: with cell 2, the texels of its corners
        0, 1, 2 and then the spare."""
        n = self.mesh.n_faces
        if self.cell == 1:
            return np.arange(n, dtype=np.int64)[:, None]
        br, bc = np.divmod(np.arange(n, dtype=np.int64), self.atlas_width // 2)
        top, bottom, left, right = 2 * br, 2 * br + 1, 2 * bc, 2 * bc + 1
        w = self.atlas_width
        return np.stack(
            [bottom * w + left, bottom * w + right, top * w + left, top * w + right], axis=1
        )


def atlas_size(n_faces: int) -> tuple[int, int]:
    """``(width, height)`` of a near-square atlas with one texel per triangle.

    ``width = ceil(√F)`` and ``height = ceil(F / width)``, each rounded up to a multiple
    of 4 (and at least 4).
    """
    if n_faces < 1:
        raise InputError(f"an atlas needs at least one triangle, got {n_faces}")
    width = _round_up(int(np.ceil(np.sqrt(n_faces))), ATLAS_MULTIPLE)
    height = _round_up(-(-n_faces // width), ATLAS_MULTIPLE)
    return width, height


def _round_up(n: int, multiple: int) -> int:
    return max(multiple, -(-n // multiple) * multiple)


def texel_atlas(vertices: NDArray[Any], faces: NDArray[Any], cell: int = 1) -> TexelMesh:
    """Unshare the vertices (3 per triangle, like MobileNeRF's quads) and map each triangle
    into the atlas.

    ``cell = 1``: triangle ``t`` gets texel ``t``, all three UVs at that texel's centre
    ``u = (col + ½)/W``, ``v = 1 − (row + ½)/H`` (docs/formats.md: row 0 is the top).
    ``cell = 2``: triangle ``t`` gets the 2×2 block ``t``; its corners 0, 1, 2 sit at the
    centres of the block's bottom-left, bottom-right and top-left texels, so nearest
    sampling splits the triangle into three regions of their own features (the top-right
    texel, beyond the hypotenuse, is a spare that no interior point samples).
    """
    v, f = _check_triangles(vertices, faces)
    n = int(f.shape[0])
    if cell == 2:
        cols, rows = atlas_size(n)
        width, height = 2 * cols, 2 * rows
        surface = TexelMesh(
            Mesh(
                v[f].reshape(-1, 3),
                np.zeros((3 * n, 2), np.float32),
                np.arange(3 * n, dtype=np.int32).reshape(n, 3),
            ),
            width,
            height,
            cell=2,
        )
        corners = surface.texels_of_faces()[:, :3].reshape(-1)
        row, col = np.divmod(corners, width)
        uv = np.stack([(col + 0.5) / width, 1.0 - (row + 0.5) / height], axis=1)
        mesh = Mesh(surface.mesh.vertices, uv.astype(np.float32), surface.mesh.faces)
        return TexelMesh(mesh=mesh, atlas_width=width, atlas_height=height, cell=2)
    if cell != 1:
        raise InputError(f"texels per triangle side must be 1 or 2, got {cell}")
    width, height = atlas_size(n)
    row, col = np.divmod(np.arange(n), width)
    uv = np.stack([(col + 0.5) / width, 1.0 - (row + 0.5) / height], axis=1)
    mesh = Mesh(
        vertices=v[f].reshape(-1, 3),
        uvs=np.repeat(uv, 3, axis=0).astype(np.float32),
        faces=np.arange(3 * n, dtype=np.int32).reshape(n, 3),
    )
    return TexelMesh(mesh=mesh, atlas_width=width, atlas_height=height)


# -- 4. per-triangle positions -------------------------------------------------------------
def face_centroids(mesh: Mesh) -> F64:
    """(F, 3) world centroid of every triangle (where to sample the field to initialize
    each triangle's texel features)."""
    return mesh.vertices.astype(np.float64)[mesh.faces].mean(axis=1)


# -- 5. the whole stage --------------------------------------------------------------------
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
    cell: int = 1,
) -> TexelMesh:
    """Marching cubes → keep the triangles the training cameras see → one texel each.

    Raises:
        InputError: when the field has no surface at ``level``, or fewer than ``min_faces``
            triangles are seen by any training camera.
    """
    vertices, faces = extract_surface(density, space, level)
    if space.kind == "ndc":
        vertices, faces = with_backdrop(vertices, faces, space, density.shape[0])
    seen = visible_faces(vertices, faces, cameras, supersample)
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
    return texel_atlas(vertices, faces[seen], cell)


def texel_neighbours(surface: TexelMesh) -> NDArray[np.int32]:
    """Pairs of neighbouring texels, (E, 2) flat texel indices.

    The un-shared vertices are merged back by exact position (they are copies) and every
    triangle edge is keyed by its two merged vertex ids; triangles with a common key are
    neighbours. With one texel per triangle a pair is the two triangles' texels; with 2×2
    blocks the texels at the same shared vertex are paired (both ends of the edge), and
    each block's own texels are paired with each other. Texel training uses the pairs for
    its smoothness prior.
    """
    mesh = surface.mesh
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
    texels = surface.texels_of_faces()
    if surface.cell == 1:
        pairs = np.stack([texels[face[same], 0], texels[face[same + 1], 0]], axis=1)
        return pairs.astype(np.int32)
    a, b = face[same], face[same + 1]
    across = [
        np.stack([texels[a, slot[same, e]], texels[b, slot[same + 1, e]]], axis=1) for e in (0, 1)
    ]
    inner = [texels[:, [i, j]] for i, j in ((0, 1), (1, 2), (2, 0), (3, 1), (3, 2))]
    return np.concatenate(across + inner).astype(np.int32)
