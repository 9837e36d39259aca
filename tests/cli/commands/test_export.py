"""``nerfhub export`` (cli/commands/export.py): MobileNeRF's viewer layout."""

from __future__ import annotations

from pathlib import Path

from tests.cli.conftest import nerfhub


def test_export_writes_the_mobilenerf_files(rep_dir: Path, tmp_path: Path) -> None:
    res = nerfhub(
        "export", "--rep", rep_dir, "--out", tmp_path / "m", "--width", "16", "--bits", "3"
    )
    assert res.returncode == 0, res.stderr
    for name in ("shape0.obj", "shape0.pngfeat0.png", "shape0.pngfeat1.png", "mlp.json"):
        assert (tmp_path / "m" / name).is_file(), name
    assert f"wrote MobileNeRF layout to {tmp_path / 'm'}" in res.stdout
