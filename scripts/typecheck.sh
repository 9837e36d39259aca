#!/usr/bin/env bash
# mypy over the import names. The repository maps folders to packages (pyproject.toml:
# core/ -> nerfhub, cli/ -> nerfhub.cli, offline/ -> nerfhub.offline, ...), which mypy cannot follow through the
# editable install's import hook, so we lay out a symlink tree under .mypy-src/ that has
# the installed shape and check that (strict for nerfhub, nerfhub.cache, nerfhub.server).
set -euo pipefail
cd "$(dirname "$0")/.."
root=.mypy-src/nerfhub
rm -rf .mypy-src
mkdir -p "$root"
for f in core/*.py core/py.typed; do ln -s "../../$f" "$root/$(basename "$f")"; done
for pkg in cli offline cache server; do ln -s "../../$pkg" "$root/$pkg"; done
exec .venv/bin/mypy --config-file pyproject.toml -p nerfhub "$@"
