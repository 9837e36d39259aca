"""The ``nerfhub`` console script end to end, in subprocesses like a user runs it."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nerfhub.offline.data.dataset import load_dataset
from nerfhub.offline.scene.mlp import MLPWeights, SlimmableMLP
from nerfhub.offline.scene.representation import Representation
from tests.offline.scenes import quad, quadrant_atlas
from tests.offline.training_fixtures import shared_small_training, small_overrides


def nerfhub(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "nerfhub", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        check=False,
    )


@pytest.fixture(scope="module")
def builtin_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("data") / "builtin"
    res = nerfhub(
        "data", "builtin", "--out", out, "--size", "24", "--train", "3", "--val", "1", "--test", "2"
    )
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="module")
def rep_dir(tmp_path_factory: pytest.TempPathFactory, builtin_dir: Path) -> Path:
    ds = load_dataset(builtin_dir, load_images=False)
    rep = Representation(
        scene_type="synthetic",
        mesh=quad(half=0.6),
        atlas=quadrant_atlas(),
        mlp=SlimmableMLP(MLPWeights.random(32, seed=1), (16, 32)),
        frames=ds.frames(),
    )
    return rep.save(tmp_path_factory.mktemp("rep") / "rep")


def test_cli_imports_neither_jax_nor_the_offline_pipeline() -> None:
    code = (
        "import sys, nerfhub.cli as c; c.build_parser(); "
        "bad = [m for m in ('jax', 'numba', 'nerfhub.offline') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.parametrize("args", [[], ["data"], ["render"], ["render", "--rep", "x"]])
def test_usage_errors_exit_2(args: list[str]) -> None:
    assert nerfhub(*args).returncode == 2


def test_help_explains_every_subcommand() -> None:
    res = nerfhub("--help")
    assert res.returncode == 0
    for sub in ("demo", "data", "render", "export"):
        assert sub in res.stdout
    assert "supersampled" in nerfhub("render", "--help").stdout


def test_data_info_reports_the_builtin_scene(builtin_dir: Path) -> None:
    res = nerfhub("data", "info", builtin_dir, "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["format"] == "blender"
    assert info["scene_type"] == "synthetic"
    assert info["splits"] == {"train": 3, "val": 1, "test": 2}
    assert info["resolution"] == [24, 24]
    text = nerfhub("data", "info", builtin_dir)
    assert text.returncode == 0
    assert "blender" in text.stdout


def test_data_info_on_a_missing_folder_names_it(tmp_path: Path) -> None:
    res = nerfhub("data", "info", tmp_path / "nowhere")
    assert res.returncode == 2
    assert "nowhere" in res.stderr
    assert "Traceback" not in res.stderr


def test_builtin_refuses_a_non_empty_out(builtin_dir: Path) -> None:
    before = sorted(p.name for p in builtin_dir.iterdir())
    res = nerfhub("data", "builtin", "--out", builtin_dir, "--size", "16")
    assert res.returncode == 2
    assert "not empty" in res.stderr
    assert sorted(p.name for p in builtin_dir.iterdir()) == before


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


def test_render_of_a_broken_representation_names_the_file(tmp_path: Path) -> None:
    (tmp_path / "rep").mkdir()
    res = nerfhub("render", "--rep", tmp_path / "rep", "--out", tmp_path / "o")
    assert res.returncode == 2
    assert "representation.json" in res.stderr


def test_export_writes_the_mobilenerf_files(rep_dir: Path, tmp_path: Path) -> None:
    res = nerfhub(
        "export", "--rep", rep_dir, "--out", tmp_path / "m", "--width", "16", "--bits", "3"
    )
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "m" / "shape0.pngfeat1.png").is_file()


@pytest.mark.slow
def test_demo_builds_publishes_and_serves_the_builtin_scene(
    tmp_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """The README's first command: build once (train, profile, publish), then serve it."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    # The README's command, made small: the built-in scene at the training tests' size (in
    # the home as the demo leaves it, so it says "already built") trained with their short
    # recipe through --set (compiled already by the session's shared training of that very
    # scene: the full-size tiny training was ~110 of this test's 190 s beside the other
    # worker) and a small search (the demo's own 20 generations of 50 were 211 of ~300 s;
    # the search is test_profile's). The flow is what this tests.
    data, _ = shared_small_training(tmp_path_factory)
    shutil.copytree(data, tmp_path / "scenes" / "builtin")
    search = ["--views", "3", "--generations", "3", "--population", "20"]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "nerfhub",
            "demo",
            "--home",
            str(tmp_path),
            "--port",
            str(port),
            *search,
            *small_overrides(),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        manifest = None
        deadline = time.monotonic() + 900
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                url = f"http://127.0.0.1:{port}/scenes/builtin"
                with urllib.request.urlopen(url, timeout=2) as resp:
                    manifest = json.load(resp)
                    break
            except OSError:
                time.sleep(1)
        assert manifest is not None, "the demo never served the scene"
        assert manifest["scene"] == "builtin"
        assert set(manifest["assets"]) == {"geometry", "feat0", "feat1", "mlp"}
        sha = manifest["assets"]["mlp"]["sha256"]
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/assets/{sha}") as resp:
            assert hashlib.sha256(resp.read()).hexdigest() == sha
    finally:
        proc.send_signal(signal.SIGINT)  # graceful shutdown
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-2000:]
    assert f"http://127.0.0.1:{port}/?scene=builtin" in out
    assert "the built-in scene is already built" in out
    assert "preset tiny" in out  # with the --set of the short recipe
    assert "PSNR" in out
    gens = [int(g) for g in re.findall(r"evaluated in (\d+) generations", out)]
    assert len(gens) == 4, gens  # every width
    assert max(gens) <= 3, gens  # with the search asked for
    assert (tmp_path / "store" / "catalogs" / "builtin.json").is_file()
    again = nerfhub("demo", "--home", tmp_path, "--no-serve")
    assert again.returncode == 0, again.stderr
    assert "already built" in again.stdout
    assert "already published" in again.stdout


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--set", "field.bogus=1"], "bogus"),
        (["--set", "texels.batch=0"], "batch"),
        (["--preset", "huge"], "invalid choice"),
    ],
)
def test_train_bad_settings_exit_2_and_write_nothing(
    builtin_dir: Path, tmp_path: Path, extra: list[str], message: str
) -> None:
    res = nerfhub("train", builtin_dir, "--out", tmp_path / "out", *extra)
    assert res.returncode == 2
    assert message in res.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [(["--set", "field.bogus=1"], "bogus"), (["--set", "texels.batch=0"], "batch")],
)
def test_demo_bad_settings_exit_2_before_writing_anything(
    tmp_path: Path, extra: list[str], message: str
) -> None:
    home = tmp_path / "home"
    res = nerfhub("demo", "--home", home, "--no-serve", *extra)
    assert res.returncode == 2
    assert message in res.stderr
    assert not home.exists()  # not even the built-in scene


def test_train_help_lists_the_settings() -> None:
    res = nerfhub("train", "--help")
    assert res.returncode == 0
    assert "field.fine_steps" in res.stdout or "fine_steps" in res.stdout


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
