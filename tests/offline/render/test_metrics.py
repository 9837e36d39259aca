"""PSNR and SSIM, cross-checked against scikit-image."""

from __future__ import annotations

import numpy as np
import pytest
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from nerfhub.errors import InputError
from nerfhub.offline.render.metrics import PSNR_CEILING_DB, psnr, score_set, ssim


def noisy_pair(seed: int, shape: tuple[int, ...], sigma: float) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.random(shape)
    return a, np.clip(a + sigma * rng.standard_normal(shape), 0, 1)


@pytest.mark.parametrize(
    ("seed", "shape", "sigma"),
    [
        (0, (32, 40, 3), 0.05),
        (1, (64, 64, 3), 0.2),
        (2, (20, 25), 0.01),
        (3, (11, 11, 3), 0.1),
    ],
)
def test_ssim_matches_scikit_image(seed: int, shape: tuple[int, ...], sigma: float) -> None:
    a, b = noisy_pair(seed, shape, sigma)
    ref = structural_similarity(
        a,
        b,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        data_range=1.0,
        channel_axis=-1 if len(shape) == 3 else None,
    )
    assert ssim(a, b) == pytest.approx(ref, abs=1e-9)


def test_psnr_matches_scikit_image_and_caps_identical_images() -> None:
    a, b = noisy_pair(4, (16, 16, 3), 0.1)
    assert psnr(a, b) == pytest.approx(peak_signal_noise_ratio(a, b, data_range=1.0), abs=1e-9)
    assert psnr(a, a) == PSNR_CEILING_DB
    assert ssim(a, a) == pytest.approx(1.0)


def test_set_scores_average_per_image_values() -> None:
    pairs = [noisy_pair(s, (16, 16, 3), 0.05 * (s + 1)) for s in range(3)]
    scores = score_set([p for p, _ in pairs], [t for _, t in pairs])
    assert scores.mean_psnr == pytest.approx(np.mean([psnr(p, t) for p, t in pairs]))
    assert scores.psnr[0] > scores.psnr[2]
    assert set(scores.to_json()) >= {"psnr_db", "ssim", "per_image_psnr_db"}


def test_bad_inputs_are_rejected() -> None:
    with pytest.raises(InputError, match="shape"):
        psnr(np.zeros((4, 4)), np.zeros((4, 5)))
    with pytest.raises(InputError, match="11"):
        ssim(np.zeros((8, 8)), np.zeros((8, 8)))
    with pytest.raises(InputError, match="no images"):
        score_set([], [])
