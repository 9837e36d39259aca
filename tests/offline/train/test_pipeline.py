"""The whole training pipeline on a small built-in scene (the tiny preset, cut down)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.data.load import load_dataset
from nerfhub.offline.render.metrics import psnr
from nerfhub.offline.render.reference import SceneRenderer
from nerfhub.offline.scene.atlas import truncate_bits
from nerfhub.offline.scene.representation import Representation
from nerfhub.offline.train.pipeline import train_scene
from tests.offline.training_fixtures import (
    copy_of_small_training,
    shared_small_training,
    small_config,
)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shared small scene (read only): ``trained`` was trained on this very folder, so
    the stage fingerprints (which hold the data path) match it."""
    return shared_small_training(tmp_path_factory)[0]


@pytest.fixture(scope="module")
def trained(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "out"
    copy_of_small_training(tmp_path_factory, out)
    return out


def train_views(data: Path) -> tuple[list, np.ndarray]:  # type: ignore[type-arg]
    split = load_dataset(data, splits=("train",)).split("train")
    assert split.images is not None
    return [f.camera for f in split.frames], split.images


def mean_psnr(renderer: SceneRenderer, cams: list, images: np.ndarray) -> float:  # type: ignore[type-arg]
    return float(
        np.mean([psnr(renderer.render(c).rgb, img) for c, img in zip(cams, images, strict=True)])
    )


def test_writes_model_baseline_and_report(trained: Path) -> None:
    report = json.loads((trained / "train_report.json").read_text())
    model = Representation.load(trained / "model")
    baseline = Representation.load(trained / "baseline")
    assert model.widths == (16, 32, 48, 64)
    assert baseline.widths == (16,)
    assert sorted(model.mlp.finetuned) == [(w, d) for w in (16, 32, 48, 64) for d in (1, 2, 3, 4)]
    assert model.mesh.n_faces == report["triangles"] > 100
    assert {f.split for f in model.frames} == {"train", "val", "test"}
    assert report["peak_memory_gb"] > 0
    assert set(report["eval"]) == {"model", "baseline", "stages"}
    # stage by stage: the field's own render and the mesh in its colours, on the test views
    stages = report["eval"]["stages"]
    assert stages["views"] == report["eval"]["model"]["views"]
    assert 10.0 < stages["bake_psnr_db"] < 60.0
    assert 10.0 < stages["field_psnr_db"] < 60.0
    assert report["patch"] == model.patch >= 1
    assert model.atlas.width == report["atlas"][0]


def test_every_width_renders_the_scene_above_a_floor(trained: Path, data: Path) -> None:
    cams, images = train_views(data)
    model = Representation.load(trained / "model")
    scores = {
        w: mean_psnr(SceneRenderer.for_variant(model, width=w), cams, images) for w in model.widths
    }
    assert min(scores.values()) > 17.0, scores
    assert scores[64] >= scores[16] - 0.5, scores
    base = mean_psnr(
        SceneRenderer.for_variant(Representation.load(trained / "baseline")), cams, images
    )
    assert base > 17.0


def test_fine_tuned_mlp_beats_the_plain_one_at_one_bit(trained: Path, data: Path) -> None:
    cams, images = train_views(data)
    model = Representation.load(trained / "model")
    tuned = SceneRenderer.for_variant(model, width=16, bits=1)
    plain = SceneRenderer(model.mesh, truncate_bits(model.atlas, 1), model.mlp.master.sliced(16))
    assert mean_psnr(tuned, cams, images) > mean_psnr(plain, cams, images) + 0.5


def test_an_interrupted_run_resumes_to_the_same_result(
    trained: Path, data: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    for stage_to_kill, at in (("field", 70), ("texels", 100), ("smf", 300)):

        def kill(stage: str, done: int, total: int, info: dict, s=stage_to_kill, a=at) -> None:  # type: ignore[type-arg]
            if stage == s and done >= a:
                raise KeyboardInterrupt

        with pytest.raises(KeyboardInterrupt):
            train_scene(data, out, small_config(), progress=kill, log=lambda _: None)
    train_scene(data, out, small_config(), log=lambda _: None)
    for name in ("model", "baseline"):
        for f in ("feat0.png", "feat1.png", "mlp.json", "geometry.npz"):
            assert (out / name / f).read_bytes() == (trained / name / f).read_bytes(), (name, f)


def test_changed_later_settings_reuse_the_earlier_stages(
    trained: Path, data: Path, tmp_path: Path
) -> None:
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(trained, out)
    field_cache = (out / "work" / "field.npz").stat().st_mtime_ns
    said: list[str] = []
    other = replace(small_config(), smf=replace(small_config().smf, steps=20))
    train_scene(data, out, other, log=said.append)
    assert any("recomputing smf" in line for line in said), said
    assert (out / "work" / "field.npz").stat().st_mtime_ns == field_cache
    assert (out / "model" / "feat0.png").read_bytes() == (
        trained / "model" / "feat0.png"
    ).read_bytes()
    assert (out / "model" / "mlp.json").read_bytes() != (
        trained / "model" / "mlp.json"
    ).read_bytes()


def test_blank_images_are_refused(tmp_path: Path, data: Path) -> None:
    import shutil

    from PIL import Image

    blank = tmp_path / "blank"
    shutil.copytree(data, blank)
    for png in (blank / "train").glob("*.png"):
        Image.new("RGBA", (40, 40), (0, 0, 0, 0)).save(png)
    with pytest.raises(InputError, match="blank"):
        train_scene(blank, tmp_path / "out", small_config(), log=lambda _: None)
