"""``nerfhub train`` (cli/commands/train.py): bad settings stop it before it writes."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.cli.conftest import nerfhub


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


def test_train_help_lists_the_settings() -> None:
    res = nerfhub("train", "--help")
    assert res.returncode == 0
    assert "field.fine_steps" in res.stdout or "fine_steps" in res.stdout
