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
very bytes it publishes).

A decoder starts every triangle at its smallest point index (``canonical_faces``), and
vertex ``i`` from there carries corner ``P_i``. With one texel per triangle the corner
does not matter. With larger patches it does: a triangle the decoder starts at another
corner than the trained one sees its patch turned, which maps no square texel grid onto
itself, so the encoder resamples that triangle's texels (``implicit_sources``). The
build trains each triangle from the corner the edgebreaker numbers lowest
(``first_corners``), so most triangles arrive unturned; patches of ``K > 1`` use the
edgebreaker coder only (``implicit_coders``), and profiling renders what the client draws
(``client_geometry``).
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
    """The Draco coders ``qt`` 0 uses for patches of ``patch`` texels: both with one texel
    per triangle (a turned triangle samples the same texel), the edgebreaker alone for
    larger patches, whose turned triangles resample (module docstring): one coder, so a
    variant's image depends on (width, bd, qp) alone, as every other variant's."""
    return (0, 1) if int(patch) == 1 else (1,)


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
    """A decoder's view of a ``qt 0`` geometry: triangle k of (points, faces) unshared and
    turned to start at its smallest point index, its corners those of patch slot k."""
    f = canonical_faces(faces)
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
    """(points, faces) of Draco bytes, in the decoder's order, each triangle starting at
    its smallest point index (``canonical_faces``)."""
    decoded = draco_mesh(data)
    return np.asarray(decoded.points, np.float32), canonical_faces(decoded.faces)


def canonical_faces(faces: NDArray[np.integer]) -> I64:
    """Each triangle's indices turned (orientation kept) to start at its smallest one: the
    first corner a decoder gives a triangle's patch (module docstring), which Draco's
    edgebreaker moves less than its own first corner when the input is turned to it."""
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    turn = np.argmin(f, axis=1)
    return np.take_along_axis(f, (turn[:, None] + np.arange(3)[None]) % 3, axis=1)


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


_MATCHES: OrderedDict[tuple[str, int], tuple[I64, I64, I64]] = OrderedDict()
_MATCHES_KEPT = 8


def _mesh_key(mesh: Mesh) -> str:
    h = hashlib.sha256()
    for a in (mesh.vertices, mesh.uvs, mesh.faces):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def turns(original: NDArray[np.floating], decoded: NDArray[np.floating]) -> I64:
    """(Fd,) for matched triangles (Fd, 3, 3) each, ``r`` with decoded vertex ``i`` at
    original vertex ``(i − r) mod 3`` (the turn of the three closest to the original)."""
    dec = np.asarray(decoded, np.float64)
    rolled = np.stack([np.roll(dec, -r, axis=1) for r in range(3)], axis=1)  # (Fd, 3, 3, 3)
    err = ((rolled - np.asarray(original, np.float64)[:, None]) ** 2).sum(axis=(2, 3))
    return np.argmin(err, axis=1).astype(np.int64)


def draco_match(mesh: Mesh, level: int, data: bytes | None = None) -> tuple[I64, I64]:
    """``(order, turn)`` of the triangles a decoder of ``mesh`` at Draco ``level`` sees, in
    its order: the original triangle of each (``match_faces``) and how it is turned
    (``turns``; after ``canonical_faces``). Computed once per coder (at qp 14, the closest
    positions) and kept; with ``data`` (the bytes to publish), their decoded triangles must
    be the ones it was computed from, else it is computed from them."""
    key = (_mesh_key(mesh), coder(level))
    hit = _MATCHES.get(key)
    original = mesh.vertices[mesh.faces]
    if hit is None:
        points, faces = decode_positions(encode_positions(mesh, 14, level))
        order = match_faces(original, points[faces])
        hit = (order, turns(original[order], points[faces]), faces)
        _MATCHES[key] = hit
        while len(_MATCHES) > _MATCHES_KEPT:
            _MATCHES.popitem(last=False)
    else:
        _MATCHES.move_to_end(key)
    if data is not None:
        points, faces = decode_positions(data)
        if faces.shape != hit[2].shape or not (faces == hit[2]).all():
            order = match_faces(original, points[faces])
            return order, turns(original[order], points[faces])
    return hit[0], hit[1]


def draco_order(mesh: Mesh, level: int, data: bytes | None = None) -> I64:
    """The ``order`` of ``draco_match``."""
    return draco_match(mesh, level, data)[0]


def implicit_sources(
    mesh: Mesh, width: int, height: int, patch: int, order: I64, turn: I64 | None = None
) -> I64:
    """(W·H,) for every texel of the atlas a ``qt 0`` decoder samples, the texel of the
    trained atlas it holds (−1: no decoded triangle's). Slot k takes the texels of the slot
    of original triangle ``order[k]``, texel j to texel j in ``PatchLayout.local_texels``
    order (an even half onto an odd one is the exact reflection). A triangle the decoder
    sees turned (``turn[k] ≠ 0``, patches of ``K > 1``) takes, for each of its texels, the
    original's texel at the same point of the triangle (nearest resampling, the only loss
    implicit addressing has)."""
    order = np.asarray(order, np.int64)
    n = len(order)
    out = np.full(width * height, -1, np.int64)
    if not n:
        return out
    layout = PatchLayout(max(mesh.n_faces, n), patch, width, height)
    src_slots = face_slots(mesh, width, height, patch)[order]
    full = layout.texels_of_faces()
    src = full[src_slots].copy()  # (n, T)
    if patch > 1 and turn is not None and np.any(turn):
        bary = layout.texel_barycentrics()  # (T, 3), in the decoded slot's corner order
        moved = np.flatnonzero(np.asarray(turn) % 3)
        for r in (1, 2):
            sel = moved[np.asarray(turn)[moved] % 3 == r]
            if not len(sel):
                continue
            # decoded vertex i is original vertex (i − r) mod 3: its weight moves there
            b_orig = np.roll(bary, -r, axis=1)
            faces = np.repeat(src_slots[sel], len(bary))
            src[sel] = layout.texel_at(faces, np.tile(b_orig, (len(sel), 1))).reshape(
                len(sel), len(bary)
            )
    out[full[:n].reshape(-1)] = src.reshape(-1)
    return out


def implicit_atlas(
    atlas: FeatureAtlas, mesh: Mesh, order: I64, patch: int = 1, turn: I64 | None = None
) -> FeatureAtlas:
    """The atlas a ``qt 0`` decoder samples (``implicit_sources``)."""
    return remapped_atlas(
        atlas, implicit_sources(mesh, atlas.width, atlas.height, patch, order, turn)
    )


def remapped_atlas(atlas: FeatureAtlas, sources: NDArray[np.int64]) -> FeatureAtlas:
    """``atlas`` with texel t taken from texel ``sources[t]``; −1 is transparent (0)."""
    out = []
    used = sources >= 0
    for img in (atlas.feat0, atlas.feat1):
        flat = np.zeros((sources.shape[0], 4), np.uint8)
        flat[used] = img.reshape(-1, 4)[sources[used]]
        out.append(flat.reshape(atlas.height, atlas.width, 4))
    return FeatureAtlas(out[0], out[1])


def client_geometry(mesh: Mesh, width: int, height: int, patch: int, qp: int) -> tuple[Mesh, I64]:
    """What a ``qt 0`` client of an edgebreaker geometry at ``qp`` draws: its mesh (decoded
    positions and order, implicit UVs) and ``implicit_sources`` (each of its texels' trained
    texel) — the exact client view for profiling patches of ``K > 1``, whose turned
    triangles resample their texels."""
    data = encode_positions(mesh, qp, 6)
    points, faces = decode_positions(data)
    order, turn = draco_match(mesh, 6, data)
    client = implicit_mesh(points, faces, width, height, patch)
    return client, implicit_sources(mesh, width, height, patch, order, turn)


def first_corners(vertices: NDArray[np.floating], faces: NDArray[np.integer]) -> I64:
    """``faces`` turned (orientation kept) so each starts at the corner an edgebreaker
    decoder numbers lowest (``canonical_faces``): a mesh trained so is decoded unturned
    for most triangles, so implicit addressing of its patches resamples few."""
    f = np.asarray(faces, np.int64)
    n = int(f.shape[0])
    if not n:
        return f
    v = np.asarray(vertices, np.float32)
    soup = Mesh(
        v[f].reshape(-1, 3),
        np.zeros((3 * n, 2), np.float32),
        np.arange(3 * n, dtype=np.int32).reshape(n, 3),
    )
    order, matched = draco_match(soup, 6)
    turn = np.zeros(n, np.int64)
    turn[order] = matched
    # decoded vertex 0 is original vertex (−r) mod 3: start the original there
    start = (-turn) % 3
    return np.take_along_axis(f, (start[:, None] + np.arange(3)[None]) % 3, axis=1)


def quantized_original(mesh: Mesh, qp: int) -> Mesh:
    """``mesh`` with the positions a ``qt 0`` decoder sees at ``qp``, in the original
    triangle order and with the original UVs: it renders exactly as the decoder's mesh
    with ``implicit_atlas`` (the same triangles sampling the same features), so quality
    is profiled without the permutation."""
    data = encode_positions(mesh, qp, 6)
    points, faces = decode_positions(data)
    order, turn = draco_match(mesh, 6, data)
    verts = np.array(mesh.vertices[mesh.faces], np.float32)  # (F, 3, 3)
    uvs = np.asarray(mesh.uvs[mesh.faces], np.float32)  # (F, 3, 2)
    # each decoded triangle turned back to start at its original's first vertex
    back = (turn[:, None] + np.arange(3)[None]) % 3
    verts[order] = np.take_along_axis(points[faces], back[:, :, None], axis=1)
    keep = np.zeros(mesh.n_faces, bool)
    keep[order] = True  # a triangle Draco dropped (degenerate at qp) is not drawn
    n = int(keep.sum())
    return Mesh(
        verts[keep].reshape(-1, 3),
        uvs[keep].reshape(-1, 2),
        np.arange(3 * n, dtype=np.int32).reshape(n, 3),
    )
