"""offline/data/images.py: decoding any image mode to RGBA, compositing, atomic PNG writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nerfhub.errors import InputError
from nerfhub.offline.data.dataset import DatasetError
from nerfhub.offline.data.images import (
    check_image_sizes,
    composite_on_white,
    read_composited,
    read_composited_stack,
    read_image,
    read_image_size,
    write_png,
)


def png_bytes(pixels: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    Image.fromarray(pixels).save(buf, format="PNG")
    return buf.getvalue()


@pytest.fixture
def rgba_pixels() -> np.ndarray:
    return np.random.default_rng(3).integers(0, 256, size=(6, 8, 4), dtype=np.uint8)


# -- reading ----------------------------------------------------------------------------------
def test_read_rgba_exact(tmp_path: Path, save_png, rgba_pixels) -> None:
    save_png(tmp_path / "a.png", rgba_pixels)
    out = read_image(tmp_path / "a.png")
    assert out.dtype == np.float32
    assert out.shape == (6, 8, 4)
    np.testing.assert_array_equal(out, rgba_pixels.astype(np.float32) / np.float32(255))


def test_read_rgb_gets_alpha_one(tmp_path: Path, save_png, rgba_pixels) -> None:
    save_png(tmp_path / "a.png", rgba_pixels[..., :3])
    out = read_image(tmp_path / "a.png")
    np.testing.assert_allclose(out[..., :3], rgba_pixels[..., :3] / 255.0, rtol=0, atol=1e-7)
    assert np.all(out[..., 3] == 1.0)


def test_read_jpeg(tmp_path: Path) -> None:
    Image.new("RGB", (5, 4), (200, 100, 50)).save(tmp_path / "a.jpg", quality=100)
    out = read_image(tmp_path / "a.jpg")
    assert out.shape == (4, 5, 4)
    np.testing.assert_allclose(out[0, 0, :3], [200 / 255, 100 / 255, 50 / 255], atol=3 / 255)


def test_read_grayscale_repeated(tmp_path: Path, save_png) -> None:
    gray = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    save_png(tmp_path / "g.png", gray)
    out = read_image(tmp_path / "g.png")
    for c in range(3):
        np.testing.assert_allclose(out[..., c], gray / 255.0, atol=1e-7)
    assert np.all(out[..., 3] == 1.0)


def test_read_gray_alpha(tmp_path: Path) -> None:
    Image.new("LA", (2, 2), (51, 102)).save(tmp_path / "la.png")
    out = read_image(tmp_path / "la.png")
    np.testing.assert_allclose(out[0, 0], [0.2, 0.2, 0.2, 0.4], atol=1e-7)


def test_read_palette_with_transparency(tmp_path: Path) -> None:
    im = Image.new("P", (3, 1))
    im.putpalette([255, 0, 0, 0, 255, 0] + [0] * 762)
    im.putdata([0, 1, 1])
    im.save(tmp_path / "p.png", transparency=0)
    out = read_image(tmp_path / "p.png")
    np.testing.assert_array_equal(out[0, 0, 3], 0.0)
    np.testing.assert_array_equal(out[0, 1], [0.0, 1.0, 0.0, 1.0])


def test_read_16bit_grayscale_scaled(tmp_path: Path) -> None:
    values = np.array([[0, 1000, 32768, 65535]], dtype=np.uint16)
    Image.fromarray(values).save(tmp_path / "g16.png")
    with Image.open(tmp_path / "g16.png") as im:
        assert im.mode.startswith("I")
    out = read_image(tmp_path / "g16.png")
    np.testing.assert_allclose(out[0, :, 0], values[0] / 65535.0, rtol=1e-6)
    assert np.all(out[..., 3] == 1.0)


def test_read_16bit_colour_exact(tmp_path: Path) -> None:
    imagecodecs = pytest.importorskip("imagecodecs")
    values = np.array([[[0, 300, 65535, 40000], [1, 2, 3, 65535]]], dtype=np.uint16)
    (tmp_path / "c16.png").write_bytes(imagecodecs.png_encode(values))
    out = read_image(tmp_path / "c16.png")
    np.testing.assert_allclose(out, values / 65535.0, rtol=1e-6)  # finer than 8 bits
    rgb = np.ascontiguousarray(values[..., :3])
    (tmp_path / "rgb16.png").write_bytes(imagecodecs.png_encode(rgb))
    out = read_image(tmp_path / "rgb16.png")
    np.testing.assert_allclose(out[..., :3], rgb / 65535.0, rtol=1e-6)
    assert np.all(out[..., 3] == 1.0)


def test_read_image_size_matches(tmp_path: Path, save_png, rgba_pixels) -> None:
    save_png(tmp_path / "a.png", rgba_pixels)
    assert read_image_size(tmp_path / "a.png") == (8, 6)


@pytest.mark.parametrize("reader", [read_image, read_image_size])
def test_missing_file(tmp_path: Path, reader) -> None:
    with pytest.raises(DatasetError, match="not found") as err:
        reader(tmp_path / "nope.png")
    assert "nope.png" in str(err.value)
    assert err.value.path == tmp_path / "nope.png"


@pytest.mark.parametrize("reader", [read_image, read_image_size])
def test_not_an_image(tmp_path: Path, reader) -> None:
    (tmp_path / "t.png").write_text("hello, not a png")
    with pytest.raises(DatasetError, match="not a readable image") as err:
        reader(tmp_path / "t.png")
    assert "t.png" in str(err.value)


@pytest.mark.parametrize("reader", [read_image, read_image_size])
def test_truncated_png(tmp_path: Path, reader) -> None:
    noise = np.random.default_rng(0).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    data = png_bytes(noise)
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="corrupt or truncated") as err:
        reader(tmp_path / "cut.png")
    assert "cut.png" in str(err.value)


def test_corrupt_crc_caught_without_decoding(tmp_path: Path) -> None:
    data = bytearray(png_bytes(np.zeros((4, 4, 3), np.uint8)))
    data[-20] ^= 0xFF  # inside the image data chunk or its CRC
    (tmp_path / "bad.png").write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"bad\.png"):
        read_image_size(tmp_path / "bad.png")


def test_folder_is_not_an_image(tmp_path: Path) -> None:
    (tmp_path / "d.png").mkdir()
    with pytest.raises(DatasetError, match="folder"):
        read_image(tmp_path / "d.png")


# -- compositing --------------------------------------------------------------------------------
def test_composite_on_white_half_red() -> None:
    rgb, alpha = composite_on_white(np.array([[[1.0, 0.0, 0.0, 0.5]]], dtype=np.float32))
    np.testing.assert_allclose(rgb[0, 0], [1.0, 0.5, 0.5])
    np.testing.assert_allclose(alpha, [[0.5]])
    assert rgb.dtype == np.float32
    assert alpha.dtype == np.float32


def test_composite_extremes_and_batch() -> None:
    rgba = np.zeros((2, 1, 2, 4), np.float32)
    rgba[0, 0, 0] = [0.2, 0.3, 0.4, 1.0]  # opaque: kept
    rgba[1, 0, 1] = [0.2, 0.3, 0.4, 0.0]  # transparent: white
    rgb, alpha = composite_on_white(rgba)
    assert rgb.shape == (2, 1, 2, 3)
    assert alpha.shape == (2, 1, 2)
    np.testing.assert_allclose(rgb[0, 0, 0], [0.2, 0.3, 0.4])
    np.testing.assert_allclose(rgb[1, 0, 1], [1.0, 1.0, 1.0])


def test_composite_rgb_passthrough() -> None:
    rgb_in = np.full((2, 2, 3), 0.25, np.float32)
    rgb, alpha = composite_on_white(rgb_in)
    np.testing.assert_array_equal(rgb, rgb_in)
    assert np.all(alpha == 1.0)


def test_composite_bad_shape() -> None:
    with pytest.raises(InputError, match="RGB or RGBA"):
        composite_on_white(np.zeros((2, 2, 2)))


def test_read_composited_and_downscale(tmp_path: Path, save_png) -> None:
    px = np.zeros((2, 2, 4), np.uint8)
    px[0, 0] = [255, 0, 0, 255]  # opaque red; the rest transparent -> white
    save_png(tmp_path / "a.png", px)
    rgb, alpha = read_composited(tmp_path / "a.png", 2)
    np.testing.assert_allclose(rgb, [[[1.0, 0.75, 0.75]]])
    np.testing.assert_allclose(alpha, [[0.25]])


def test_stack_rejects_other_size(tmp_path: Path, save_png) -> None:
    save_png(tmp_path / "a.png", np.zeros((6, 8, 4), np.uint8))
    save_png(tmp_path / "b.png", np.zeros((5, 8, 4), np.uint8))
    paths = [tmp_path / "a.png", tmp_path / "b.png"]
    for workers in (1, 2):
        with pytest.raises(DatasetError, match=r"8x5 but a\.png is 8x6") as err:
            read_composited_stack(paths, (8, 6), reference="a.png", workers=workers)
        assert err.value.path == tmp_path / "b.png"
    with pytest.raises(DatasetError, match=r"8x5 but a\.png is 8x6"):
        check_image_sizes(paths, (8, 6), "a.png")


def test_stack_shapes(tmp_path: Path, save_png, rgba_pixels) -> None:
    paths = []
    for i in range(3):
        save_png(tmp_path / f"{i}.png", np.roll(rgba_pixels, i, axis=0))
        paths.append(tmp_path / f"{i}.png")
    rgb, alpha = read_composited_stack(paths, (8, 6), 2, reference="0.png", workers=2)
    assert rgb.shape == (3, 3, 4, 3)
    assert alpha.shape == (3, 3, 4)
    one_rgb, one_alpha = read_composited(paths[2], 2)
    np.testing.assert_array_equal(rgb[2], one_rgb)
    np.testing.assert_array_equal(alpha[2], one_alpha)


# -- writing ----------------------------------------------------------------------------------
def test_write_png_float_rounding(tmp_path: Path) -> None:
    values = np.array([[[-0.1, 0.5, 1.2], [0.2, 0.999, 0.001]]], dtype=np.float32)
    write_png(tmp_path / "out" / "f.png", values)
    back = np.asarray(Image.open(tmp_path / "out" / "f.png"))
    np.testing.assert_array_equal(back, [[[0, 128, 255], [51, 255, 0]]])


@pytest.mark.parametrize("channels", [None, 1, 3, 4])
def test_write_png_uint8_roundtrip(tmp_path: Path, channels: int | None) -> None:
    shape = (5, 7) if channels is None else (5, 7, channels)
    px = np.random.default_rng(1).integers(0, 256, shape, dtype=np.uint8)
    write_png(tmp_path / "u.png", px)
    back = np.asarray(Image.open(tmp_path / "u.png"))
    np.testing.assert_array_equal(back, px.reshape(5, 7, -1).squeeze(-1) if channels == 1 else px)


def test_write_png_read_back_float(tmp_path: Path, rgba_pixels) -> None:
    write_png(tmp_path / "r.png", rgba_pixels.astype(np.float64) / 255.0)
    np.testing.assert_allclose(read_image(tmp_path / "r.png"), rgba_pixels / 255.0, atol=1e-7)


def test_write_png_is_atomic_and_overwrites(tmp_path: Path) -> None:
    write_png(tmp_path / "x.png", np.zeros((2, 2, 3), np.uint8))
    write_png(tmp_path / "x.png", np.full((2, 2, 3), 255, np.uint8))
    assert [p.name for p in tmp_path.iterdir()] == ["x.png"]  # no temporary left behind
    assert np.all(np.asarray(Image.open(tmp_path / "x.png")) == 255)


@pytest.mark.parametrize(
    ("image", "problem"),
    [
        (np.zeros((2, 2, 2), np.float32), "expected an"),
        (np.zeros((0, 2, 3), np.float32), "empty"),
        (np.full((2, 2, 3), np.nan, np.float32), "NaN"),
        (np.zeros((2, 2, 3), np.int32), "dtype"),
    ],
)
def test_write_png_bad_input(tmp_path: Path, image: np.ndarray, problem: str) -> None:
    with pytest.raises(InputError, match=problem) as err:
        write_png(tmp_path / "bad.png", image)
    assert "bad.png" in str(err.value)
    assert not (tmp_path / "bad.png").exists()
