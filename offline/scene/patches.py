"""Texel patches: each triangle's own share of the feature atlas (docs/formats.md "Texel patches").

MobileNeRF gives every quad a K×K patch of texels (paper §3.1, MobileNeRF §3.3). Our meshes
are triangles, so two triangles share one block of ``K`` rows × ``K + 1`` columns: the
even triangle ``2b`` takes the block's upper-left half, the odd triangle ``2b + 1`` the
lower-right half, each ``K(K + 1)/2`` texels, disjoint. ``K`` (``patch``) is the number of
texels along a triangle's legs; ``patch = 1`` is one texel per triangle, triangle ``t`` at
texel ``t``.

In a block's own texel coordinates (``x`` to the right in columns, ``y`` down in rows,
texel ``(c, r)`` covering ``[c, c+1) × [r, r+1)``) the even triangle's corners are::

    P0 = (a, a)    P1 = (a + L, a)    P2 = (a, a + L)

with ``a = 1/4`` and ``L = K − 3/4`` (``a = 1/2``, ``L = 0`` when ``K = 1``: all three at
the texel's centre), so nearest sampling reads exactly the texels ``c + r ≤ K − 1`` with a
quarter-texel margin on every side (Draco's UV quantization may move a corner without
reaching a neighbour's texel). The odd triangle is the even one reflected through the
block's centre: corner ``(x, y) → (K + 1 − x, K − y)``, texel ``(c, r) → (K − c, K − 1 − r)``,
which maps one half onto the other exactly: texel ``j`` of both halves, in
``local_texels`` order, are reflections of one another.

A triangle's vertex ``i`` carries corner ``P_i``: the texel a point samples follows from its
barycentric coordinates and the triangle's index alone, which is what implicit texel
addressing (``offline/encode/layout.py``) relies on.

Blocks are laid out row-major, ``W // (K + 1)`` per row; the atlas is near-square with sides
a multiple of 4 (``atlas_shape``), at most ``MAX_ATLAS_SIDE`` (``check_fits``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError

I64 = NDArray[np.int64]
F64 = NDArray[np.float64]

#: atlas sides are multiples of 4 (texture upload alignment)
ATLAS_MULTIPLE = 4
#: the largest atlas side a build makes: WebGL 2 guarantees 2048, and 4096 is what every
#: WebGL 2 phone and desktop GPU reports (docs/facts.md "Texture limits")
MAX_ATLAS_SIDE = 4096
#: the corners' inset from the triangle's texels, in texels
MARGIN = 0.25


class PatchError(InputError):
    """A patch setting that cannot be laid out (too large for the atlas limit)."""


def texels_per_triangle(patch: int) -> int:
    """``K(K + 1)/2``: the texels a triangle of a ``patch``-texel layout owns."""
    return patch * (patch + 1) // 2


def atlas_shape(n_faces: int, patch: int) -> tuple[int, int]:
    """``(width, height)`` of the near-square atlas holding ``n_faces`` triangles.

    ``width`` is ``ceil(√(F · K(K+1)/2))`` rounded up to a multiple of 4 (at least
    ``K + 1``); ``height`` the rows of blocks that takes, ``K`` texels each, rounded up the
    same way. With ``K = 1`` this is the one-texel-per-triangle atlas: texel ``t`` at row
    ``t // W``, column ``t % W``.
    """
    if n_faces < 1:
        raise InputError(f"an atlas needs at least one triangle, got {n_faces}")
    _check_patch(patch)
    side = math.ceil(math.sqrt(n_faces * texels_per_triangle(patch)))
    width = _round_up(max(side, patch + 1), ATLAS_MULTIPLE)
    per_row = width // (patch + 1)
    blocks = math.ceil(n_faces / 2)
    rows = math.ceil(blocks / per_row)
    return width, _round_up(rows * patch, ATLAS_MULTIPLE)


def largest_patch(n_faces: int, limit: int = MAX_ATLAS_SIDE) -> int:
    """The largest ``K`` whose atlas of ``n_faces`` triangles fits ``limit`` on both sides
    (0 when not even one texel per triangle fits)."""
    best = 0
    for k in range(1, 65):
        w, h = atlas_shape(n_faces, k)
        if max(w, h) > limit:
            break
        best = k
    return best


def check_fits(n_faces: int, patch: int, limit: int = MAX_ATLAS_SIDE) -> tuple[int, int]:
    """``atlas_shape``, or a ``PatchError`` that names the largest patch that fits."""
    w, h = atlas_shape(n_faces, patch)
    if max(w, h) > limit:
        best = largest_patch(n_faces, limit)
        fix = (
            f"the largest that fits is {best} (--set patch={best}, or a lower texel_density)"
            if best
            else "not even one texel per triangle fits: use a coarser surface"
        )
        raise PatchError(
            f"{n_faces} triangles with {patch}×{patch}-texel patches need a {w}×{h} atlas, "
            f"beyond the {limit}-texel limit of WebGL textures; {fix}"
        )
    return w, h


def even_corners(patch: int) -> F64:
    """(3, 2) block-local corners ``P0, P1, P2`` of the even triangle (module docstring)."""
    _check_patch(patch)
    a, length = (0.5, 0.0) if patch == 1 else (MARGIN, patch - 3.0 * MARGIN)
    return np.array([[a, a], [a + length, a], [a, a + length]], np.float64)


@dataclass(frozen=True)
class PatchLayout:
    """Where every triangle of an ``n_faces`` mesh lives in a ``width × height`` atlas."""

    n_faces: int
    patch: int
    width: int
    height: int

    def __post_init__(self) -> None:
        _check_patch(self.patch)
        if self.width < self.patch + 1 or self.height < self.patch:
            raise InputError(
                f"a {self.width}×{self.height} atlas cannot hold {self.patch}-texel patches"
            )
        if self.n_faces > self.capacity:
            raise InputError(
                f"{self.n_faces} triangles do not fit a {self.width}×{self.height} atlas "
                f"with {self.patch}×{self.patch}-texel patches ({self.capacity} fit)"
            )

    @classmethod
    def for_faces(cls, n_faces: int, patch: int) -> PatchLayout:
        w, h = check_fits(n_faces, patch)
        return cls(n_faces, patch, w, h)

    @property
    def blocks_per_row(self) -> int:
        return self.width // (self.patch + 1)

    @property
    def texels_per_face(self) -> int:
        return texels_per_triangle(self.patch)

    @property
    def capacity(self) -> int:
        """How many triangles the atlas holds."""
        return 2 * self.blocks_per_row * (self.height // self.patch)

    def block_origin(self, faces: I64) -> tuple[I64, I64]:
        """(column, row) of the top-left texel of each triangle's block."""
        b = np.asarray(faces, np.int64) // 2
        br, bc = np.divmod(b, self.blocks_per_row)
        return bc * (self.patch + 1), br * self.patch

    def local_corners(self, faces: I64) -> F64:
        """(N, 3, 2) block-local corners of the triangles ``faces`` (odd ones reflected)."""
        k = self.patch
        even = even_corners(k)
        odd = np.array([k + 1.0, float(k)]) - even
        f = np.asarray(faces, np.int64)
        return np.where((f % 2 == 1)[:, None, None], odd[None], even[None])

    def corner_uvs(self) -> NDArray[np.float32]:
        """(F, 3, 2) UV of every triangle's three corners (row 0 at ``v = 1``)."""
        f = np.arange(self.n_faces, dtype=np.int64)
        x0, y0 = self.block_origin(f)
        local = self.local_corners(f)
        x = x0[:, None] + local[..., 0]
        y = y0[:, None] + local[..., 1]
        return np.stack([x / self.width, 1.0 - y / self.height], axis=-1).astype(np.float32)

    def local_texels(self, odd: bool) -> tuple[I64, I64]:
        """(columns, rows) block-local of a half's ``K(K+1)/2`` texels, in one fixed order:
        row by row of the even half, the odd half their reflections."""
        k = self.patch
        r, c = np.nonzero(np.add.outer(np.arange(k), np.arange(k)) <= k - 1)
        if odd:
            return (k - c).astype(np.int64), (k - 1 - r).astype(np.int64)
        return c.astype(np.int64), r.astype(np.int64)

    def texels_of_faces(self) -> I64:
        """(F, K(K+1)/2) flat texels ``row · W + col`` each triangle owns, in
        ``local_texels`` order (so texel ``j`` of an even and of an odd triangle are
        reflections of one another)."""
        f = np.arange(self.n_faces, dtype=np.int64)
        x0, y0 = self.block_origin(f)
        out = np.empty((self.n_faces, texels_per_triangle(self.patch)), np.int64)
        for parity in (0, 1):
            sel = f % 2 == parity
            c, r = self.local_texels(bool(parity))
            out[sel] = (y0[sel, None] + r[None]) * self.width + x0[sel, None] + c[None]
        return out

    def used(self) -> NDArray[np.bool_]:
        """(H, W) True for the texels some triangle owns."""
        flat = np.zeros(self.width * self.height, np.bool_)
        flat[self.texels_of_faces().reshape(-1)] = True
        return flat.reshape(self.height, self.width)

    def texel_at(self, faces: I64, bary: F64) -> I64:
        """Flat texel sampled at barycentric coordinates ``bary`` (N, 3) of triangles
        ``faces`` (N,) — nearest sampling of the interpolated UV, as the renderers do."""
        f = np.asarray(faces, np.int64)
        local = self.local_corners(f)
        p = np.einsum("nk,nkd->nd", np.asarray(bary, np.float64), local)
        x0, y0 = self.block_origin(f)
        col = np.clip(np.floor(x0 + p[:, 0]), 0, self.width - 1).astype(np.int64)
        row = np.clip(np.floor(y0 + p[:, 1]), 0, self.height - 1).astype(np.int64)
        return row * self.width + col

    def texel_barycentrics(self) -> F64:
        """(K(K+1)/2, 3) barycentric coordinates, in the even triangle, of the point each of
        its texels stands for: the texel's centre, or for a texel the hypotenuse cuts, the
        centroid of the corner of it inside the triangle."""
        if self.patch == 1:
            return np.array([[1 / 3, 1 / 3, 1 / 3]])
        c, r = self.local_texels(False)
        corners = even_corners(self.patch)
        a, length = corners[0, 0], corners[1, 0] - corners[0, 0]
        x, y = c + 0.5, r + 0.5
        cut = x + y > 2 * a + length
        x = np.where(cut, c + (1.0 - MARGIN) / 3.0, x)
        y = np.where(cut, r + (1.0 - MARGIN) / 3.0, y)
        s = np.maximum((x - a) / length, 0.0)
        t = np.maximum((y - a) / length, 0.0)
        return np.stack([np.maximum(1.0 - s - t, 0.0), s, t], axis=1)


def _check_patch(patch: int) -> None:
    if not isinstance(patch, (int, np.integer)) or isinstance(patch, bool) or patch < 1:
        raise InputError(
            f"patch (texels along a triangle's side) must be an integer >= 1, got {patch!r}"
        )


def _round_up(n: int, multiple: int) -> int:
    return max(multiple, -(-n // multiple) * multiple)
