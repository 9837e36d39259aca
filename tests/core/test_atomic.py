"""Atomic writes (core/atomic.py): a reader sees the old state or the new one, never half."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

from nerfhub.atomic import atomic_directory, atomic_write_bytes, atomic_write_text
from nerfhub.errors import InputError


def test_a_write_replaces_the_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "deep" / "f.json"
    atomic_write_text(target, "old")
    atomic_write_bytes(target, b"new", mode=0o600)
    assert target.read_bytes() == b"new"
    assert stat.S_IMODE(target.stat().st_mode) == 0o600
    assert sorted(p.name for p in target.parent.iterdir()) == ["f.json"]


def test_a_failed_write_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "f.bin"
    atomic_write_bytes(target, b"old")
    with pytest.raises(TypeError):
        atomic_write_bytes(target, "not bytes")  # type: ignore[arg-type]
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]


def test_a_folder_appears_only_when_its_body_succeeds(tmp_path: Path) -> None:
    final = tmp_path / "out"

    def interrupted() -> None:
        with atomic_directory(final) as tmp:
            (tmp / "half").write_text("x")
            raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        interrupted()
    assert not final.exists()
    assert list(tmp_path.iterdir()) == []
    with atomic_directory(final) as tmp:
        (tmp / "whole").write_text("y")
    assert [p.name for p in final.iterdir()] == ["whole"]


def test_a_folder_is_replaced_only_when_asked(tmp_path: Path) -> None:
    final = tmp_path / "out"
    final.mkdir()
    (final / "old").write_text("o")
    with pytest.raises(InputError, match="not empty"), atomic_directory(final):
        pass
    with atomic_directory(final, overwrite=True) as tmp:
        (tmp / "new").write_text("n")
    assert [p.name for p in final.iterdir()] == ["new"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_a_file_where_the_folder_goes_is_refused(tmp_path: Path) -> None:
    (tmp_path / "out").write_text("a file")
    with pytest.raises(InputError, match="not a folder"), atomic_directory(tmp_path / "out"):
        pass
