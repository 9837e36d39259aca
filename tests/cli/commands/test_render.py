"""``nerfhub render`` (cli/commands/render.py, offline/render/views.py): one PNG per view,
named after the dataset's images, scored against them on request; bad input writes nothing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nerfhub.offline.data.load import load_dataset
from nerfhub.offline.scene.mlp import MLPWeights, SlimmableMLP
from nerfhub.offline.scene.representation import Representation
from tests.cli.conftest import nerfhub
from tests.offline.scenes import quad, quadrant_atlas


def test_render_writes_one_png_per_view_named_after_the_dataset(
    rep_dir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "renders"
    res = nerfhub("render", "--rep", rep_dir, "--out", out, "--split", "test", "--width", "16")
    assert res.returncode == 0, res.stderr
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*.png")) == [
        "test/r_0.png",
        "test/r_1.png",
    ]
    img = np.asarray(Image.open(out / "test" / "r_0.png"))
    assert img.shape == (24, 24, 3)
    assert (img < 255).any()  # the quad is in view
    manifest = json.loads((out / "render.json").read_text())
    assert manifest["width"] == 16
    assert manifest["bits"] == 8
    assert manifest["representation"] == str(rep_dir)
    assert manifest["views"] == ["test/r_0.png", "test/r_1.png"]
    assert "rendered 2 test views at width 16, 8 bits" in res.stdout


def test_render_scores_against_ground_truth(
    rep_dir: Path, builtin_dir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "scored"
    res = nerfhub(
        "render",
        "--rep",
        rep_dir,
        "--data",
        builtin_dir,
        "--split",
        "train",
        "--every",
        "2",
        "--score",
        "--out",
        out,
    )
    assert res.returncode == 0, res.stderr
    scores = json.loads((out / "scores.json").read_text())
    assert len(scores["per_image_psnr_db"]) == 2  # views 0 and 2 of 3
    assert 0 < scores["psnr_db"] < 40
    assert "PSNR" in res.stdout


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--width", "48"], "width 48"),
        (["--split", "val", "--bits", "9"], "bit depth"),
        (["--score"], "--data"),
        (["--store", "s", "--name", "n"], "not both"),
    ],
)
def test_render_bad_input_exits_2_and_writes_nothing(
    rep_dir: Path, tmp_path: Path, extra: list[str], message: str
) -> None:
    out = tmp_path / "never"
    res = nerfhub("render", "--rep", rep_dir, "--out", out, *extra)
    assert res.returncode == 2
    assert message in res.stderr
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_render_of_a_split_the_representation_lacks_names_it(rep_dir: Path, tmp_path: Path) -> None:
    res = nerfhub("render", "--rep", rep_dir, "--out", tmp_path / "o", "--split", "nope")
    assert res.returncode == 2
    assert f"{rep_dir}: the representation stores no 'nope' cameras" in res.stderr
    assert "--data DATA_DIR" in res.stderr


def test_render_of_a_broken_representation_names_the_file(tmp_path: Path) -> None:
    (tmp_path / "rep").mkdir()
    res = nerfhub("render", "--rep", tmp_path / "rep", "--out", tmp_path / "o")
    assert res.returncode == 2
    assert "representation.json" in res.stderr


def test_render_with_data_matches_the_representations_resolution(
    builtin_dir: Path, tmp_path: Path
) -> None:
    half = load_dataset(builtin_dir, downscale=2, load_images=False)
    rep = Representation(
        scene_type="synthetic",
        mesh=quad(half=0.6),
        atlas=quadrant_atlas(),
        mlp=SlimmableMLP(MLPWeights.random(16, seed=1), (16,)),
        frames=half.frames(),
    ).save(tmp_path / "rep")
    out = tmp_path / "r"
    res = nerfhub("render", "--rep", rep, "--data", builtin_dir, "--score", "--out", out)
    assert res.returncode == 0, res.stderr
    assert np.asarray(Image.open(out / "test" / "r_0.png")).shape == (12, 12, 3)
    # --native: at the dataset's own resolution, scored against its full-size images
    full = tmp_path / "full"
    res = nerfhub(
        "render", "--rep", rep, "--data", builtin_dir, "--score", "--native", "--out", full
    )
    assert res.returncode == 0, res.stderr
    assert np.asarray(Image.open(full / "test" / "r_0.png")).shape == (24, 24, 3)
    assert json.loads((full / "scores.json").read_text())["psnr_db"] > 0
    res = nerfhub("render", "--rep", rep, "--native", "--out", tmp_path / "x")
    assert res.returncode == 2
    assert "--native needs --data" in res.stderr
    assert not (tmp_path / "x").exists()
