"""``nerfhub``'s top level (cli/main.py): the subcommands it lists, lean imports, exit codes."""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys

import pytest

from tests.cli.conftest import nerfhub

# the module (``nerfhub.cli.main`` is also the name of its function, which the package exports)
cli = importlib.import_module("nerfhub.cli.main")

#: modules that neither ``nerfhub --help`` nor ``nerfhub serve`` may import
HEAVY = ("jax", "numba", "nerfhub.offline")


def _imported_by(code: str, modules: tuple[str, ...]) -> list[str]:
    """Which of ``modules`` a fresh interpreter has imported after running ``code``."""
    probe = (
        f"import sys\n{code}\n"
        f"print('imported:' + ','.join(m for m in {modules!r} if m in sys.modules))"
    )
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    last = res.stdout.strip().splitlines()[-1]
    return [m for m in last.removeprefix("imported:").split(",") if m]


def test_cli_imports_neither_jax_nor_the_offline_pipeline() -> None:
    assert _imported_by("import nerfhub.cli as c; c.build_parser()", HEAVY) == []


def test_help_imports_neither_jax_nor_aiohttp() -> None:
    code = (
        "from nerfhub.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit as exc:\n    assert exc.code == 0\n"
    )
    assert _imported_by(code, (*HEAVY, "aiohttp")) == []


def test_serve_imports_neither_jax_nor_the_offline_pipeline() -> None:
    # a store that does not exist: the settings are refused after the server is imported
    code = "from nerfhub.cli import main\nassert main(['serve', '--store', '/nonexistent']) == 2"
    assert _imported_by(code, (*HEAVY, "aiohttp")) == ["aiohttp"]


def test_every_command_module_registers_its_subcommand_in_order() -> None:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    names = [m.__name__.rsplit(".", 1)[1] for m in cli.COMMANDS]
    assert list(sub.choices) == names
    for name, p in sub.choices.items():
        leaves = [p]
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                leaves = list(a.choices.values())
        for leaf in leaves:
            assert callable(leaf.get_default("handler")), name


@pytest.mark.parametrize("args", [[], ["data"], ["render"], ["render", "--rep", "x"]])
def test_usage_errors_exit_2(args: list[str]) -> None:
    assert nerfhub(*args).returncode == 2


def test_help_explains_every_subcommand() -> None:
    res = nerfhub("--help")
    assert res.returncode == 0
    for sub in ("demo", "data", "render", "export"):
        assert sub in res.stdout
    assert "supersampled" in nerfhub("render", "--help").stdout


def test_errors_exit_2_and_interrupts_130(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from nerfhub.cli.commands import export
    from nerfhub.errors import InputError

    def bad(args: argparse.Namespace) -> int:
        raise InputError("no such thing")

    def interrupted(args: argparse.Namespace) -> int:
        raise KeyboardInterrupt

    argv = ["export", "--rep", "r", "--out", "o"]
    monkeypatch.setattr(export, "run", bad)
    assert cli.main(argv) == 2
    assert capsys.readouterr().err == "nerfhub: error: no such thing\n"
    monkeypatch.setattr(export, "run", interrupted)
    assert cli.main(argv) == 130
    assert capsys.readouterr().err == "nerfhub: interrupted\n"
