"""offline/data/downscale.py: exact box averaging, remainder cropping, camera scaling."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.data.downscale import area_downscale, downscale_camera, downscaled_size
from nerfhub.offline.data.images import composite_on_white


def test_hand_computed_2x2() -> None:
    a = np.arange(16, dtype=np.float32).reshape(4, 4)
    # blocks: [[0,1,4,5],[2,3,6,7]] / [[8,9,12,13],[10,11,14,15]]
    expected = np.array([[2.5, 4.5], [10.5, 12.5]], dtype=np.float32)
    out = area_downscale(a, 2)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, expected)


def test_remainder_cropped_bottom_right() -> None:
    a = np.arange(5 * 7, dtype=np.float64).reshape(5, 7)
    out = area_downscale(a, 2)
    assert out.shape == (2, 3)
    expected = np.array(
        [[a[r : r + 2, c : c + 2].mean() for c in (0, 2, 4)] for r in (0, 2)], dtype=np.float32
    )
    np.testing.assert_allclose(out, expected)  # row 4 and column 6 dropped


def test_shapes_hwc_and_nhwc() -> None:
    rng = np.random.default_rng(0)
    hwc = rng.random((6, 9, 3))
    nhwc = rng.random((2, 6, 9, 4))
    out = area_downscale(hwc, 3)
    assert out.shape == (2, 3, 3)
    np.testing.assert_allclose(out[1, 2], hwc[3:6, 6:9].mean(axis=(0, 1)), rtol=1e-6)
    out4 = area_downscale(nhwc, 3)
    assert out4.shape == (2, 2, 3, 4)
    np.testing.assert_allclose(out4[1], area_downscale(nhwc[1], 3))


def test_factor_one_unchanged() -> None:
    a = np.random.default_rng(1).random((3, 5, 2))
    out = area_downscale(a, 1)
    assert out.dtype == np.float32
    assert out.shape == a.shape
    np.testing.assert_array_equal(out, a.astype(np.float32))


def test_uint8_averaged_as_values() -> None:
    a = np.array([[0, 255], [255, 255]], dtype=np.uint8)
    np.testing.assert_allclose(area_downscale(a, 2), [[191.25]])


@pytest.mark.parametrize("factor", [0, -2, 1.5, True, "2"])
def test_bad_factor(factor: object) -> None:
    with pytest.raises(InputError, match="integer >= 1"):
        area_downscale(np.zeros((4, 4)), factor)  # type: ignore[arg-type]


def test_too_small_or_bad_rank() -> None:
    with pytest.raises(InputError, match="cannot downscale a 3x4 image by 5"):
        area_downscale(np.zeros((4, 3)), 5)
    with pytest.raises(InputError, match="expected"):
        area_downscale(np.zeros(4), 2)
    assert downscaled_size(9, 7, 2) == (4, 3)


@settings(max_examples=25, deadline=None)
@given(
    h=st.integers(1, 4),
    w=st.integers(1, 4),
    f=st.integers(1, 3),
    seed=st.integers(0, 2**16),
)
def test_composite_then_average_equals_premultiplied(h: int, w: int, f: int, seed: int) -> None:
    """Averaging composited colour equals compositing the premultiplied average."""
    rgba = np.random.default_rng(seed).random((h * f, w * f, 4)).astype(np.float32)
    rgb, alpha = composite_on_white(rgba)
    down_rgb, down_a = area_downscale(rgb, f), area_downscale(alpha, f)
    premult = area_downscale(rgba[..., :3] * rgba[..., 3:], f)
    np.testing.assert_allclose(down_rgb, premult + (1.0 - down_a[..., None]), atol=1e-5)
    np.testing.assert_allclose(down_a, area_downscale(rgba[..., 3], f), atol=1e-7)


def _camera(width: int, height: int) -> Camera:
    c2w = look_at(np.array([1.0, 2.0, 3.0]), np.zeros(3))
    return Camera(width, height, 50.0, 52.0, 0.5 * width + 0.3, 0.5 * height - 0.2, c2w)


def test_downscale_camera_divisible_matches_scaled() -> None:
    cam = _camera(8, 6)
    down = downscale_camera(cam, 2)
    ref = cam.scaled(0.5)
    assert (down.width, down.height) == (ref.width, ref.height) == (4, 3)
    for attr in ("fx", "fy", "cx", "cy"):
        assert getattr(down, attr) == pytest.approx(getattr(ref, attr))
    np.testing.assert_array_equal(down.c2w, cam.c2w)
    assert downscale_camera(cam, 1) is cam


def test_downscale_camera_remainder_keeps_principal_point() -> None:
    cam = _camera(9, 7)
    down = downscale_camera(cam, 2)
    assert (down.width, down.height) == (4, 3)
    assert down.cx == pytest.approx(cam.cx / 2)
    assert down.cy == pytest.approx(cam.cy / 2)
    assert down.fx == pytest.approx(25.0)
    assert down.fy == pytest.approx(26.0)
    # the ray through each small pixel's centre is the ray through the centre of its 2x2
    # block in the original image (block (i, j) covers [2i, 2i+2) x [2j, 2j+2))
    rays = down.pixel_directions()
    for j in range(down.height):
        for i in range(down.width):
            x, y = 2 * i + 1.0, 2 * j + 1.0
            d_cam = np.array([(x - cam.cx) / cam.fx, -(y - cam.cy) / cam.fy, -1.0])
            d = cam.c2w[:3, :3] @ d_cam
            np.testing.assert_allclose(rays[j, i], d / np.linalg.norm(d), atol=1e-12)
    with pytest.raises(InputError):
        cam.scaled(0.5)  # the integral-size check downscale_camera avoids
