"""Image quality metrics: PSNR and SSIM, per image and over image sets.

SSIM is the standard one of Wang et al. 2004 (paper ref. [51]): an 11-tap Gaussian window
with σ = 1.5, K1 = 0.01, K2 = 0.03, statistics over the window's *valid* positions
(no padding), computed per colour channel and averaged. This is what scikit-image's
``structural_similarity(..., gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
data_range=1)`` computes (checked in tests/offline/render/test_metrics.py) and what the NeRF
literature reports.

PSNR of identical images is infinite; profiling needs a finite number, so ``psnr`` caps it
at ``PSNR_CEILING_DB`` (documented in docs/formats.md).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import correlate1d

from nerfhub.errors import InputError

#: PSNR reported for identical images (MSE 0): 10·log10(1 / 1e-10).
PSNR_CEILING_DB = 100.0
_MSE_FLOOR = 10.0 ** (-PSNR_CEILING_DB / 10.0)

_SSIM_SIGMA = 1.5
_SSIM_RADIUS = 5  # 11 taps: scipy/skimage's truncate=3.5 at σ=1.5
_K1, _K2 = 0.01, 0.03


def _check_pair(a: NDArray[np.floating], b: NDArray[np.floating]) -> tuple[NDArray, NDArray]:
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise InputError(f"images differ in shape: {x.shape} vs {y.shape}")
    if x.ndim not in (2, 3):
        raise InputError(f"expected an (H, W) or (H, W, C) image, got shape {x.shape}")
    return x, y


def mse(a: NDArray[np.floating], b: NDArray[np.floating]) -> float:
    x, y = _check_pair(a, b)
    return float(np.mean((x - y) ** 2))


def psnr(a: NDArray[np.floating], b: NDArray[np.floating], data_range: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB, capped at ``PSNR_CEILING_DB`` for identical images."""
    err = mse(a, b) / (data_range**2)
    return float(-10.0 * np.log10(max(err, _MSE_FLOOR)))


def _gaussian_window() -> NDArray[np.float64]:
    x = np.arange(-_SSIM_RADIUS, _SSIM_RADIUS + 1, dtype=np.float64)
    w = np.exp(-0.5 * (x / _SSIM_SIGMA) ** 2)
    return w / w.sum()


def _filter_valid(img: NDArray[np.float64], window: NDArray[np.float64]) -> NDArray[np.float64]:
    out = correlate1d(img, window, axis=0, mode="constant")
    out = correlate1d(out, window, axis=1, mode="constant")
    r = _SSIM_RADIUS
    return out[r:-r, r:-r]


def ssim(a: NDArray[np.floating], b: NDArray[np.floating], data_range: float = 1.0) -> float:
    """Mean structural similarity (Gaussian window), averaged over channels."""
    x, y = _check_pair(a, b)
    if min(x.shape[0], x.shape[1]) < 2 * _SSIM_RADIUS + 1:
        raise InputError(f"SSIM needs images of at least 11×11 pixels, got {x.shape[:2]}")
    if x.ndim == 2:
        x, y = x[..., None], y[..., None]
    window = _gaussian_window()
    c1 = (_K1 * data_range) ** 2
    c2 = (_K2 * data_range) ** 2
    scores = []
    for ch in range(x.shape[2]):
        xc, yc = x[..., ch], y[..., ch]
        mu_x = _filter_valid(xc, window)
        mu_y = _filter_valid(yc, window)
        sxx = _filter_valid(xc * xc, window) - mu_x**2
        syy = _filter_valid(yc * yc, window) - mu_y**2
        sxy = _filter_valid(xc * yc, window) - mu_x * mu_y
        num = (2 * mu_x * mu_y + c1) * (2 * sxy + c2)
        den = (mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2)
        scores.append(float(np.mean(num / den)))
    return float(np.mean(scores))


@dataclass(frozen=True)
class SetScores:
    """Metrics over an image set: the per-image values and their means."""

    psnr: tuple[float, ...]
    ssim: tuple[float, ...]

    @property
    def mean_psnr(self) -> float:
        return float(np.mean(self.psnr))

    @property
    def mean_ssim(self) -> float:
        return float(np.mean(self.ssim))

    def to_json(self) -> dict[str, object]:
        return {
            "psnr_db": self.mean_psnr,
            "ssim": self.mean_ssim,
            "per_image_psnr_db": list(self.psnr),
            "per_image_ssim": list(self.ssim),
        }


def score_set(
    predictions: Iterable[NDArray[np.floating]], targets: Iterable[NDArray[np.floating]]
) -> SetScores:
    """PSNR and SSIM of each (prediction, target) pair; the set's PSNR is the mean of the
    per-image PSNRs, as NeRF papers report it."""
    p_list, s_list = [], []
    for pred, target in zip(predictions, targets, strict=True):
        p_list.append(psnr(pred, target))
        s_list.append(ssim(pred, target))
    if not p_list:
        raise InputError("no images to score")
    return SetScores(psnr=tuple(p_list), ssim=tuple(s_list))
