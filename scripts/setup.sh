#!/usr/bin/env bash
# Idempotent environment setup used by `make demo`, `make test` and the Dockerfile.
#
#   scripts/setup.sh            virtualenv + locked Python deps + nerfhub (editable) + client npm deps
#   scripts/setup.sh --browser  ... and Debian's chromium for the browser tests, varnish for
#                               the CDN topology tests and libjemalloc2 for training (apt-get,
#                               as root)
#   scripts/setup.sh --serve    lean serving node: only the server's locked deps (no JAX)
#
# Each step is skipped when its inputs (lock files, pyproject.toml, package-lock.json) are
# unchanged since the last successful run (stamp files under .venv/ and client/node_modules/).
set -euo pipefail
cd "$(dirname "$0")/.."

want_browser=0
lock=requirements/dev.lock
for arg in "$@"; do
  case "$arg" in
    --browser) want_browser=1 ;;
    --serve) lock=requirements/serve.lock ;;
    *) echo "setup.sh: unknown option $arg" >&2; exit 2 ;;
  esac
done

PYTHON=${PYTHON:-python3}
if ! "$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' 2>/dev/null; then
  echo "setup.sh: nerfhub needs Python >= 3.11 (found: $("$PYTHON" --version 2>&1)); set PYTHON=..." >&2
  exit 2
fi

hash_of() { cat "$@" | sha256sum | cut -d' ' -f1; }

# -- Python ------------------------------------------------------------------------------
if [ ! -x .venv/bin/python ]; then
  echo "==> creating virtualenv .venv"
  "$PYTHON" -m venv .venv
fi
py_stamp=.venv/.nerfhub-$(basename "$lock").stamp
py_hash=$(hash_of "$lock" pyproject.toml)
if [ "$(cat "$py_stamp" 2>/dev/null)" != "$py_hash" ]; then
  echo "==> installing Python dependencies from $lock"
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet -r "$lock"
  # without isolation first (no index needed); a venv whose setuptools cannot build an
  # editable wheel (no `wheel`) says so at length: that attempt stays quiet and the isolated
  # build, which fetches its own setuptools and wheel, reports any real failure
  .venv/bin/python -m pip install --quiet --no-deps --no-build-isolation -e . >/dev/null 2>&1 \
    || .venv/bin/python -m pip install --quiet --no-deps -e .
  echo "$py_hash" > "$py_stamp"
fi

# -- client (three.js, pinned with its lock file) -----------------------------------------
if [ -f client/package-lock.json ]; then
  if ! command -v npm >/dev/null 2>&1; then
    echo "setup.sh: npm not found; install Node.js (Debian: apt-get install nodejs npm)" >&2
    exit 2
  fi
  js_stamp=client/node_modules/.nerfhub.stamp
  js_hash=$(hash_of client/package.json client/package-lock.json)
  if [ "$(cat "$js_stamp" 2>/dev/null)" != "$js_hash" ]; then
    echo "==> npm ci in client/"
    (cd client && npm ci --no-audit --no-fund --loglevel=error)
    echo "$js_hash" > "$js_stamp"
  fi
fi

# -- Debian's chromium for the browser tests ----------------------------------------------
if [ "$want_browser" = 1 ] && [ ! -x /usr/bin/chromium ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "==> apt-get install chromium"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends chromium >/dev/null
  else
    echo "setup.sh: /usr/bin/chromium is missing; as root run: apt-get install chromium" >&2
    exit 2
  fi
fi

# -- Debian's varnish for the CDN topology tests (tests/deploy; they run their own varnishd) --
if [ "$want_browser" = 1 ] && [ ! -x /usr/sbin/varnishd ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "==> apt-get install varnish"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends varnish >/dev/null
    # The package enables a system varnishd on port 6081; the tests start their own
    # (foreground, temp working dir, free port), so stop and disable the system one.
    if command -v systemctl >/dev/null 2>&1 && systemctl is-active --quiet varnish 2>/dev/null; then
      systemctl stop varnish varnishncsa || true
      systemctl disable varnish varnishncsa >/dev/null 2>&1 || true
    elif [ -f /run/varnishd.pid ]; then
      kill "$(cat /run/varnishd.pid)" 2>/dev/null || true
    fi
  else
    echo "setup.sh: /usr/sbin/varnishd is missing; as root run: apt-get install varnish" >&2
    exit 2
  fi
fi

# -- Debian's jemalloc, under which `nerfhub train/build/profile` run (cli/malloc.py) --------
# Optional: without it they keep glibc's allocator (slower field training, same results).
have_jemalloc() {
  local f
  for f in /usr/lib/*/libjemalloc.so.2 /usr/lib64/libjemalloc.so.2 /usr/local/lib/libjemalloc.so.2; do
    [ -f "$f" ] && return 0
  done
  return 1
}
if [ "$want_browser" = 1 ] && ! have_jemalloc; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "==> apt-get install libjemalloc2"
    apt-get install -y -qq --no-install-recommends libjemalloc2 >/dev/null \
      || echo "setup.sh: libjemalloc2 not installed; training keeps glibc's allocator" >&2
  else
    echo "setup.sh: (optional) as root run: apt-get install libjemalloc2 for faster training" >&2
  fi
fi
