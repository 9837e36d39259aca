"""Implicit texel addressing: a geometry blob without texture coordinates (``qt = 0``).

Beyond the paper (its Table 1 always ships Draco texture coordinates, ``qt`` 10-14). Our
representation gives every triangle its own patch of the atlas with unshared vertices, so
Draco cannot merge any vertex and codes 3 positions and 3 UVs per triangle. Without the
UVs, Draco merges the duplicated positions into a connected mesh and its edgebreaker coder
works as intended, and the geometry shrinks by a large factor
(docs/results/profiling.md § With implicit texel addressing (QT 0)).

The rule a decoder follows (docs/formats.md "Implicit texel addressing"): **the k-th
triangle of the decoded mesh takes patch slot k** of the atlas's patch layout
(``offline/scene/patches.py``; the catalog's ``scene.patch`` gives ``K``): its vertex ``i``
gets corner ``P_i`` of the half of block ``k // 2`` that slot ``k`` names, so a point's
texel follows from the triangle's index and its barycentric coordinates. With one texel per
triangle (``K = 1``) that is texel k, row ``k // W``, column ``k % W``.

The atlas is therefore written in the decoder's triangle order, which this module finds by
decoding the geometry and matching every decoded triangle to the one it came from
(``draco_order``). Draco's order depends on its coder, not on the quantization: level 0
(sequential) and levels 1-6 (edgebreaker) give two orders, the same for every ``qp``
(``tests/offline/encode/test_layout.py`` checks it; the encoder checks it again against the
very bytes it publishes). The sequential coder also keeps each triangle's first vertex; the
edgebreaker starts a triangle at any of its three, which moves a patch's corners (a
rotation no square texel grid maps onto itself), so patches of ``K > 1`` have an implicit
layout only with the sequential coder (``implicit_coders``).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from typing import Any

import DracoPy
import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.patches import PatchLayout

#: the matching's candidates per decoded triangle (nearest original centroids)
_CANDIDATES = 8
_CHUNK = 16384
#: how far (in texels) a triangle's UV corner may sit from its slot's to count as that slot
_UV_TOLERANCE = 0.01

I64 = NDArray[np.int64]


def coder(level: int) -> int:
    """The Draco coder of a compression level: 0 sequential, 1 edgebreaker (levels 1-6)."""
    return 0 if int(level) == 0 else 1


def implicit_coders(patch: int) -> tuple[int, ...]:
    """The Draco coders whose decoded triangles can address patches of ``patch`` texels
    implicitly: both with one texel per triangle, only the sequential one (which keeps each
    triangle's first vertex) for larger patches (module docstring)."""
    return (0, 1) if int(patch) == 1 else (0,)


def face_slots(mesh: Mesh, width: int, height: int, patch: int) -> I64:
    """(F,) the patch slot each triangle of ``mesh`` occupies in a ``width × height`` atlas
    of ``patch``-texel patches: its UV corners must be that slot's corners, in order.

    Raises:
        InputError: when some triangle's UVs are not a slot's corners (an atlas that is
            not a patch layout: implicit texel addressing cannot rebuild it).
    """
    layout = PatchLayout(max(mesh.n_faces, 1), patch, width, height)
    k = int(patch)
    uv = mesh.uvs[mesh.faces].astype(np.float64)  # (F, 3, 2)
    xy = np.stack([uv[..., 0] * width, (1.0 - uv[..., 1]) * height], axis=-1)
    centre = xy.mean(axis=1)
    bx = np.floor(centre[:, 0] / (k + 1)).astype(np.int64)
    by = np.floor(centre[:, 1] / k).astype(np.int64)
    local = centre - np.stack([bx * (k + 1), by * k], axis=1)
    odd = (local.sum(axis=1) > k + 0.5).astype(np.int64)
    slot = 2 * (by * layout.blocks_per_row + bx) + odd
    ok = (bx >= 0) & (bx < layout.blocks_per_row) & (by >= 0) & (slot < layout.capacity)
    if mesh.n_faces and ok.all():
        x0, y0 = layout.block_origin(slot)
        corners = layout.local_corners(slot) + np.stack([x0, y0], axis=1)[:, None, :]
        ok &= (np.abs(corners - xy) <= _UV_TOLERANCE).all(axis=(1, 2))
    if mesh.n_faces and not ok.all():
        raise InputError(
            f"implicit texel addressing (qt 0) needs the atlas's {k}×{k}-texel patch "
            f"layout, but {int((~ok).sum())} of {mesh.n_faces} triangles have UVs of "
            "another layout: use qt 10-14"
        )
    return slot


def implicit_uvs(n_faces: int, width: int, height: int, patch: int = 1) -> NDArray[np.float32]:
    """(3F, 2) UVs of an unshared mesh whose triangle k takes patch slot k."""
    if n_faces == 0:
        return np.zeros((0, 2), np.float32)
    layout = PatchLayout(n_faces, patch, width, height)
    return layout.corner_uvs().reshape(-1, 2)


def implicit_mesh(
    points: NDArray[np.floating],
    faces: NDArray[np.integer],
    width: int,
    height: int,
    patch: int = 1,
) -> Mesh:
    """A decoder's view of a ``qt 0`` geometry: triangle k of (points, faces) unshared,
    its corners those of patch slot k."""
    f = np.asarray(faces, np.int64)
    v = np.asarray(points, np.float32)[f].reshape(-1, 3)
    n = int(f.shape[0])
    return Mesh(
        v, implicit_uvs(n, width, height, patch), np.arange(3 * n, dtype=np.int32).reshape(n, 3)
    )


def encode_positions(mesh: Mesh, qp: int, level: int) -> bytes:
    """Draco bytes of the positions and triangles alone (no texture coordinates)."""
    try:
        return bytes(
            DracoPy.encode(
                mesh.vertices,
                mesh.faces,
                quantization_bits=int(qp),
                compression_level=int(level),
                preserve_order=False,
            )
        )
    except DracoPy.EncodingFailedException as exc:
        raise InputError(f"Draco could not encode the mesh: {exc}") from exc


def draco_mesh(data: bytes) -> Any:
    """The ``DracoPy.DracoMesh`` of Draco bytes (a triangle mesh, else InputError)."""
    try:
        decoded = DracoPy.decode(bytes(data))
    except (DracoPy.FileTypeException, ValueError, RuntimeError, TypeError) as exc:
        raise InputError(f"malformed Draco geometry: {exc}") from exc
    if not isinstance(decoded, DracoPy.DracoMesh) or decoded.faces is None:
        raise InputError("Draco geometry holds a point cloud, not a triangle mesh")
    return decoded


def decode_positions(data: bytes) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """(points, faces) of Draco bytes, in the decoder's order."""
    decoded = draco_mesh(data)
    return np.asarray(decoded.points, np.float32), np.asarray(decoded.faces, np.int64)


def match_faces(original: NDArray[np.floating], decoded: NDArray[np.floating]) -> I64:
    """(Fd,) for every decoded triangle (Fd, 3, 3) the index of the original triangle
    (F, 3, 3) it came from: nearest centroids, then the closest vertices over the three
    rotations (Draco keeps a triangle's orientation, not its first vertex); a one-to-one
    assignment (a decoded triangle whose best original is taken gets its next best)."""
    from scipy.spatial import cKDTree

    orig = np.asarray(original, np.float64)
    dec = np.asarray(decoded, np.float64)
    n_o, n_d = len(orig), len(dec)
    if n_d > n_o:
        raise InputError(f"the decoded mesh has {n_d} triangles, more than the {n_o} encoded")
    if n_d == 0:
        return np.zeros(0, np.int64)
    k = min(_CANDIDATES, n_o)
    tree = cKDTree(orig.mean(axis=1))
    cand = np.zeros((n_d, k), np.int64)
    dist = np.zeros((n_d, k))
    rolled = np.stack([np.roll(dec, -r, axis=1) for r in range(3)], axis=1)  # (Fd, 3, 3, 3)
    for s in range(0, n_d, _CHUNK):
        e = min(n_d, s + _CHUNK)
        _, idx = tree.query(dec[s:e].mean(axis=1), k=k)
        idx = np.asarray(idx, np.int64).reshape(e - s, k)
        diff = rolled[s:e, None] - orig[idx][:, :, None]  # (n, k, 3 rot, 3, 3)
        d = (diff**2).sum(axis=(3, 4)).min(axis=2)  # (n, k)
        order = np.argsort(d, axis=1)
        cand[s:e] = np.take_along_axis(idx, order, axis=1)
        dist[s:e] = np.take_along_axis(d, order, axis=1)
    out = np.full(n_d, -1, np.int64)
    taken = np.zeros(n_o, bool)
    # best matches first: a decoded triangle gets its nearest original not yet taken
    for rank in range(k):
        todo = np.flatnonzero(out < 0)
        if not len(todo):
            break
        todo = todo[np.argsort(dist[todo, rank], kind="stable")]
        js = cand[todo, rank]
        _, first = np.unique(js, return_index=True)  # the closest claimant of each original
        win = first[~taken[js[first]]]
        out[todo[win]] = js[win]
        taken[js[win]] = True
    # what is left (several triangles at one place): the nearest free original
    left = np.flatnonzero(out < 0)
    if len(left):
        free = np.flatnonzero(~taken)
        free_tree = cKDTree(orig[free].mean(axis=1))
        used = np.zeros(len(free), bool)
        for i in left:
            _, idx = free_tree.query(dec[i].mean(axis=0), k=min(len(free), 64))
            for j in np.atleast_1d(idx):
                if not used[j]:
                    used[j] = True
                    out[i] = free[j]
                    break
            else:  # pragma: no cover - 64 coincident triangles
                j = int(np.flatnonzero(~used)[0])
                used[j] = True
                out[i] = free[j]
    return out


_ORDERS: OrderedDict[tuple[str, int], tuple[I64, I64]] = OrderedDict()
_ORDERS_KEPT = 8


def _mesh_key(mesh: Mesh) -> str:
    h = hashlib.sha256()
    for a in (mesh.vertices, mesh.uvs, mesh.faces):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def draco_order(mesh: Mesh, level: int, data: bytes | None = None) -> I64:
    """(Fd,) the original triangle of each triangle a decoder of ``mesh`` at Draco
    ``level`` sees, in its order. Computed once per coder (at qp 14, the closest
    positions) and kept; with ``data`` (the bytes to publish), their decoded triangles
    must be the ones that order was computed from, else the order is computed from them."""
    key = (_mesh_key(mesh), coder(level))
    hit = _ORDERS.get(key)
    if hit is None:
        points, faces = decode_positions(encode_positions(mesh, 14, level))
        order = match_faces(mesh.vertices[mesh.faces], points[faces])
        hit = (order, faces)
        _ORDERS[key] = hit
        while len(_ORDERS) > _ORDERS_KEPT:
            _ORDERS.popitem(last=False)
    else:
        _ORDERS.move_to_end(key)
    if data is not None:
        points, faces = decode_positions(data)
        if faces.shape != hit[1].shape or not (faces == hit[1]).all():
            return match_faces(mesh.vertices[mesh.faces], points[faces])
    return hit[0]


def implicit_atlas(atlas: FeatureAtlas, mesh: Mesh, order: I64, patch: int = 1) -> FeatureAtlas:
    """The atlas a ``qt 0`` decoder samples: slot k holds the texels of the slot of
    original triangle ``order[k]`` (texel j to texel j in ``PatchLayout.local_texels``
    order, which maps an even half onto an odd one exactly); texels of no decoded triangle
    are transparent (0)."""
    w, h = atlas.width, atlas.height
    src_slots = face_slots(mesh, w, h, patch)[np.asarray(order, np.int64)]
    n = len(src_slots)
    out = []
    if n:
        full = PatchLayout(max(mesh.n_faces, n), patch, w, h).texels_of_faces()
        src = full[src_slots].reshape(-1)
        dst = full[:n].reshape(-1)
    for img in (atlas.feat0, atlas.feat1):
        flat = np.zeros((w * h, 4), np.uint8)
        if n:
            flat[dst] = img.reshape(-1, 4)[src]
        out.append(flat.reshape(h, w, 4))
    return FeatureAtlas(out[0], out[1])


def quantized_original(mesh: Mesh, qp: int) -> Mesh:
    """``mesh`` with the positions a ``qt 0`` decoder sees at ``qp``, in the original
    triangle order and with the original UVs: it renders exactly as the decoder's mesh
    with ``implicit_atlas`` (the same triangles sampling the same features), so quality
    is profiled without the permutation."""
    data = encode_positions(mesh, qp, 6)
    points, faces = decode_positions(data)
    order = draco_order(mesh, 6, data)
    verts = np.array(mesh.vertices[mesh.faces], np.float32)  # (F, 3, 3)
    uvs = np.asarray(mesh.uvs[mesh.faces], np.float32)  # (F, 3, 2)
    dec = points[faces]  # (Fd, 3, 3), decoded order
    # each decoded triangle rotated to start at its original's first vertex
    rolled = np.stack([np.roll(dec, -r, axis=1) for r in range(3)], axis=1)  # (Fd, 3, 3, 3)
    err = ((rolled - verts[order][:, None]) ** 2).sum(axis=(2, 3))  # (Fd, 3)
    best = np.argmin(err, axis=1)
    verts[order] = rolled[np.arange(len(order)), best]
    keep = np.zeros(mesh.n_faces, bool)
    keep[order] = True  # a triangle Draco dropped (degenerate at qp) is not drawn
    n = int(keep.sum())
    return Mesh(
        verts[keep].reshape(-1, 3),
        uvs[keep].reshape(-1, 2),
        np.arange(3 * n, dtype=np.int32).reshape(n, 3),
    )
