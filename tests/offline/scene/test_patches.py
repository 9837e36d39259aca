"""The patch layout: every triangle's texels, disjoint, reached by its barycentrics."""

from __future__ import annotations

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.scene.patches import (
    MAX_ATLAS_SIDE,
    PatchError,
    PatchLayout,
    atlas_shape,
    check_fits,
    largest_patch,
    texels_per_triangle,
)


@pytest.mark.parametrize("patch", [1, 2, 3, 4, 7])
@pytest.mark.parametrize("n_faces", [1, 2, 5, 101])
def test_each_triangle_owns_its_texels_and_samples_only_them(patch: int, n_faces: int) -> None:
    layout = PatchLayout.for_faces(n_faces, patch)
    assert layout.width % 4 == 0
    assert layout.height % 4 == 0
    texels = layout.texels_of_faces()
    assert texels.shape == (n_faces, texels_per_triangle(patch))
    assert len(np.unique(texels)) == texels.size  # disjoint
    assert layout.used().sum() == texels.size
    # dense barycentric samples of every triangle land in exactly its own texels
    rng = np.random.default_rng(0)
    b = rng.dirichlet(np.ones(3), size=4000)
    for t in range(min(n_faces, 6)):
        hit = layout.texel_at(np.full(len(b), t), b)
        assert set(np.unique(hit).tolist()) == set(texels[t].tolist())


def test_one_texel_per_triangle_is_texel_t() -> None:
    layout = PatchLayout.for_faces(37, 1)
    w = layout.width
    np.testing.assert_array_equal(layout.texels_of_faces()[:, 0], np.arange(37))
    uv = layout.corner_uvs()
    assert np.all(uv == uv[:, :1])  # all three corners at the texel's centre
    col = np.floor(uv[:, 0, 0] * w).astype(int)
    row = np.floor((1 - uv[:, 0, 1]) * layout.height).astype(int)
    np.testing.assert_array_equal(row * w + col, np.arange(37))


@pytest.mark.parametrize("patch", [2, 3, 6])
def test_an_odd_half_is_the_even_half_reflected(patch: int) -> None:
    layout = PatchLayout.for_faces(2, patch)
    b = np.random.default_rng(1).dirichlet(np.ones(3), size=500)
    even = layout.texel_at(np.zeros(len(b), int), b)
    odd = layout.texel_at(np.ones(len(b), int), b)
    ec, er = even % layout.width, even // layout.width
    oc, orow = odd % layout.width, odd // layout.width
    np.testing.assert_array_equal(oc, patch - ec)
    np.testing.assert_array_equal(orow, patch - 1 - er)
    # texel j of both halves are reflections (the order implicit addressing copies in)
    t = layout.texels_of_faces()
    np.testing.assert_array_equal(t[1] % layout.width, patch - t[0] % layout.width)


def test_the_corners_keep_a_margin_inside_their_texels() -> None:
    layout = PatchLayout.for_faces(8, 4)
    uv = layout.corner_uvs().astype(np.float64)
    x = uv[..., 0] * layout.width
    y = (1 - uv[..., 1]) * layout.height
    frac = np.stack([x - np.floor(x), y - np.floor(y)])
    assert frac.min() >= 0.25 - 1e-6
    assert frac.max() <= 0.75 + 1e-6


def test_texel_barycentrics_lie_in_the_triangle_and_in_their_texel() -> None:
    layout = PatchLayout.for_faces(2, 4)
    bary = layout.texel_barycentrics()
    assert bary.shape == (texels_per_triangle(4), 3)
    assert bary.min() >= 0
    assert np.allclose(bary.sum(axis=1), 1)
    np.testing.assert_array_equal(
        layout.texel_at(np.zeros(len(bary), int), bary), layout.texels_of_faces()[0]
    )


def test_an_atlas_beyond_the_texture_limit_names_the_largest_patch() -> None:
    n = 200_000
    best = largest_patch(n)
    assert max(atlas_shape(n, best)) <= MAX_ATLAS_SIDE < max(atlas_shape(n, best + 1))
    with pytest.raises(PatchError, match=f"the largest that fits is {best}"):
        check_fits(n, best + 1)
    with pytest.raises(PatchError, match="not even one texel"):
        check_fits(40_000_000, 1)


def test_bad_layouts_are_refused() -> None:
    with pytest.raises(InputError, match="patch"):
        PatchLayout.for_faces(4, 0)
    with pytest.raises(InputError, match="do not fit"):
        PatchLayout(100, 2, 8, 8)
    with pytest.raises(InputError, match="at least one triangle"):
        atlas_shape(0, 2)
