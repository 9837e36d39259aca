"""The ``nerfhub`` console script: argument parsing and dispatch (cli/main.py)."""

from nerfhub.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
