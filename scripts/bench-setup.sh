#!/usr/bin/env bash
# Idempotent installs for the server benchmark only (benchmarks/bench_server.py); the tests
# need none of this. Run as root (apt-get) after scripts/setup.sh has made .venv/.
#
#   nginx   the reference static server the 1 MB / 2 KB blob figures are compared with
#   wrk     the bounded loopback load generator
#   redbot  REDbot's HTTP checker (`redbot -o text URL`); it brings httplint with it
#
# Each step is skipped when its tool is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

if [ ! -x .venv/bin/python ]; then
  echo "bench-setup.sh: no .venv; run scripts/setup.sh first" >&2
  exit 2
fi

missing=()
command -v nginx >/dev/null 2>&1 || [ -x /usr/sbin/nginx ] || missing+=(nginx)
command -v wrk >/dev/null 2>&1 || missing+=(wrk)
if [ "${#missing[@]}" -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ]; then
    echo "bench-setup.sh: need root to apt-get install ${missing[*]}" >&2
    exit 2
  fi
  echo "==> apt-get install ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}"
  # Debian's package enables and starts a system nginx on port 80; the benchmark runs its
  # own (daemon off, temp prefix), so stop the system one if it started.
  if command -v systemctl >/dev/null 2>&1 && systemctl is-active --quiet nginx 2>/dev/null; then
    systemctl stop nginx || true
  elif [ -f /run/nginx.pid ]; then
    kill "$(cat /run/nginx.pid)" 2>/dev/null || true
  fi
fi

if [ ! -x .venv/bin/redbot ]; then
  echo "==> pip install redbot"
  .venv/bin/python -m pip install --quiet redbot
fi

echo "bench-setup.sh: nginx $(nginx -v 2>&1 | sed 's/.*nginx\///'), $(wrk --version 2>&1 | head -1 | cut -d' ' -f1-2), redbot at .venv/bin/redbot"
