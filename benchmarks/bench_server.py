"""Server benchmark (issue 5 targets): nerfhub serve against nginx, side by side, on loopback.

Run: ``.venv/bin/python benchmarks/bench_server.py [--duration 30] [--connections 200]
[--quick]`` (``make bench-server`` installs nginx, wrk and REDbot first with
``scripts/bench-setup.sh``). Writes ``benchmarks/results/server.json`` and
``docs/results/server.md`` (``--quick`` is a smoke check and writes neither unless
``--write``). Exits 1 when a target is missed.

What is measured, all in ONE run so that the ratios compare like with like:

1. A temporary store holds a generated catalog ``demo`` (``tests/cache/factories``, as the
   server tests build theirs) plus two random blobs, 1 MiB and 2 KiB (seeded, so their
   sha256 is the same on every run).
2. ``nerfhub serve --store STORE --no-access-log`` (origin mode) and an nginx (the Debian
   package; ``daemon off``, a temp prefix, ``worker_processes 1``, ``sendfile on``,
   ``access_log off``) serving the SAME two files (hard links to the store's blobs) under
   the same ``/assets/<sha256>`` paths, with the same immutable ``Cache-Control`` and CORS
   headers nerfhub sends. Both listen on 127.0.0.1 only.
3. wrk (bounded: a fixed number of keep-alive connections, one thread unless told
   otherwise) measures requests/s, bytes/s and latency percentiles; a small Lua script
   prints them as JSON. Each short measurement is repeated (3 times by default, the
   servers alternating within each round) after one unrecorded warm-up run, and the
   MEDIAN is reported:

   - ``GET /scenes/demo`` with no context and with the context headers
     (``NeRF-Device-Class``, ``NeRF-Quality-Tolerance``, ``NeRF-FPS-Target``): target
     ≥ 3,000 requests/s;
   - the 1 MiB blob, nerfhub vs nginx: target ≥ 70 % of nginx's throughput (the body is
     the same file, so the ratio of requests/s is the ratio of body bytes/s);
   - the 2 KiB blob, nerfhub vs nginx: the ratio is reported (issue 5: aiohttp's own
     ``FileResponse`` reaches about 7 % of nginx on 2 KB files);
   - a calibration row (``--no-reference`` skips it): a plain aiohttp app answering the
     same paths with ``web.FileResponse`` (the reference issue 5 quotes: 80-95 % of nginx
     on 1 MB, about 7 % on 2 KB), so that a gap can be told apart from the machine's;
   - if ``nerfhub.server.edge`` exists: both blobs through an edge (``nerfhub serve
     --origin URL --cache-dir DIR --cache-size BYTES``) warmed with one GET each, as
     extra rows (ratio against the same nginx).

4. One long run, ``--connections`` (200) connections for ``--duration`` (30) seconds,
   against a mix of manifests (no context, headers, query parameters, Client Hints) and
   assets (2 KiB, 1 MiB, a single range, a multi-range): target zero errors, counting
   every non-2xx status (the Lua ``response`` hook tallies them) and every socket error
   (connect, read, write, timeout after ``--timeout``); p50/p90/p99/p99.9 reported.
5. REDbot (``redbot -o har URL``) on a manifest (plain and with query context) and on
   both assets: every note of level BAD is reported (target: none); WARN notes are listed.

Machine note: the load generator and the server(s) share the same CPUs (on the reference
machine, 2 cores), so each figure is a lower bound of what the server alone would reach;
wrk uses one thread to leave the other core to the server. wrk does not correct for
coordinated omission: its latencies are those of a closed loop of connections.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import importlib.metadata
import importlib.util
import json
import os
import platform
import random
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # tests.cache.factories (the server tests' catalog builder)

from nerfhub.cache.catalog import Catalogs  # noqa: E402
from nerfhub.cache.store import BlobStore  # noqa: E402
from tests.cache.factories import make_catalog  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "server.json"
NOTE = ROOT / "docs" / "results" / "server.md"
VENV_BIN = Path(sys.executable).parent

BIG_SIZE = 1 << 20
SMALL_SIZE = 2 << 10
SCENE = "demo"
TARGET_MANIFEST_RPS = 3000.0
TARGET_BIG_RATIO = 0.70
#: the context headers a viewer sends (context.py); pixel-7 has no LUT: the conservative
#: default for an unknown device class decides
CONTEXT_HEADERS = {
    "NeRF-Device-Class": "pixel-7",
    "NeRF-Quality-Tolerance": "1",
    "NeRF-FPS-Target": "60",
}
CLIENT_HINTS = {"Save-Data": "on", "Downlink": "2.5", "RTT": "100", "ECT": "4g"}
#: what nginx adds to its answers so that both servers send comparable headers
IMMUTABLE = "public, max-age=31536000, immutable"
EXPOSE = "Content-Range, Content-Length, ETag, Repr-Digest, Accept-Ranges"
LATENCY_PERCENTILES = (50, 75, 90, 99, 99.9)
SERVERS = ("nerfhub", "nginx", "fileresponse", "edge")

#: the reference issue 5 quotes: aiohttp's own ``FileResponse`` (sendfile) on the same files
#: and headers, in its own process (``python -c REFERENCE_APP PORT WWW``)
REFERENCE_APP = f"""
import sys
from pathlib import Path
from aiohttp import web

www = Path(sys.argv[2])
headers = {{"Cache-Control": "{IMMUTABLE}", "Access-Control-Allow-Origin": "*",
           "Access-Control-Expose-Headers": "{EXPOSE}"}}

async def asset(request):
    return web.FileResponse(www / "assets" / request.match_info["sha"], headers=headers)

async def health(request):
    return web.Response(text="ok")

app = web.Application()
app.router.add_get("/assets/{{sha}}", asset)
app.router.add_get("/healthz", health)
web.run_app(app, host="127.0.0.1", port=int(sys.argv[1]), access_log=None, print=None)
"""


class BenchError(RuntimeError):
    """A benchmark step failed (a tool missing, a server that would not start...)."""


# -- wrk and its Lua scripts ----------------------------------------------------------------
LUA_DONE = r"""
local function num(x) return string.format("%.0f", x) end
function done(summary, latency, requests)
  local e = summary.errors
  local p = {}
  for _, q in ipairs({PERCENTILES}) do
    p[#p + 1] = string.format('"%g":%s', q, num(latency:percentile(q)))
  end
  local statuses = {}
  for _, t in ipairs(threads) do
    local s = t:get("statuses")
    if s then
      for k, v in pairs(s) do statuses[k] = (statuses[k] or 0) + v end
    end
  end
  local st = {}
  for k, v in pairs(statuses) do st[#st + 1] = string.format('"%d":%d', k, v) end
  io.write("BENCHJSON {",
    '"duration_us":', num(summary.duration), ",",
    '"requests":', num(summary.requests), ",",
    '"bytes":', num(summary.bytes), ",",
    '"errors":{"connect":', num(e.connect), ',"read":', num(e.read),
    ',"write":', num(e.write), ',"status":', num(e.status),
    ',"timeout":', num(e.timeout), "},",
    '"latency_us":{', table.concat(p, ","), "},",
    '"latency_mean_us":', string.format("%.1f", latency.mean), ",",
    '"latency_max_us":', num(latency.max), ",",
    '"statuses":{', table.concat(st, ","), "}}\n")
end
""".replace("PERCENTILES", ", ".join(f"{q:g}" for q in LATENCY_PERCENTILES))

#: throughput runs: no per-response hook (it makes wrk buffer every body), only ``done``
LUA_STATS = "threads = {}\nfunction setup(thread) table.insert(threads, thread) end\n" + LUA_DONE

#: the long run: a fixed cycle of requests, every response's status tallied per thread
LUA_MIX = (
    "threads = {}\n"
    "function setup(thread) table.insert(threads, thread) end\n"
    "statuses = {}\n"
    "local reqs = {}\n"
    "local i = 0\n"
    "function init(args)\n"
    "  for _, r in ipairs(MIX) do reqs[#reqs + 1] = wrk.format('GET', r[1], r[2]) end\n"
    "end\n"
    "function request()\n"
    "  i = i % #reqs + 1\n"
    "  return reqs[i]\n"
    "end\n"
    "function response(status, headers, body)\n"
    "  statuses[status] = (statuses[status] or 0) + 1\n"
    "end\n" + LUA_DONE
)


def lua_string(text: str) -> str:
    return json.dumps(text)  # a JSON string of ASCII is a valid Lua string literal


def lua_mix(requests: Sequence[tuple[str, dict[str, str]]]) -> str:
    rows = []
    for path, headers in requests:
        hs = ", ".join(f"[{lua_string(k)}] = {lua_string(v)}" for k, v in headers.items())
        rows.append(f"  {{{lua_string(path)}, {{{hs}}}}},")
    return "MIX = {\n" + "\n".join(rows) + "\n}\n" + LUA_MIX


@dataclass
class WrkRun:
    """One wrk run's figures (latencies in milliseconds)."""

    requests: int
    duration_s: float
    bytes: int
    rps: float
    bytes_per_s: float
    latency_ms: dict[str, float]
    latency_mean_ms: float
    latency_max_ms: float
    socket_errors: dict[str, int]
    status_errors: int  # wrk's own count: statuses > 399
    statuses: dict[str, int]

    @property
    def socket_error_total(self) -> int:
        return sum(self.socket_errors.values())


def parse_wrk(stdout: str) -> WrkRun:
    line = next((ln for ln in stdout.splitlines() if ln.startswith("BENCHJSON ")), None)
    if line is None:
        raise BenchError(f"wrk printed no BENCHJSON line:\n{stdout[-2000:]}")
    raw = json.loads(line.removeprefix("BENCHJSON "))
    duration_s = raw["duration_us"] / 1e6
    errors = raw["errors"]
    return WrkRun(
        requests=int(raw["requests"]),
        duration_s=duration_s,
        bytes=int(raw["bytes"]),
        rps=raw["requests"] / duration_s,
        bytes_per_s=raw["bytes"] / duration_s,
        latency_ms={f"p{k}": v / 1000 for k, v in raw["latency_us"].items()},
        latency_mean_ms=raw["latency_mean_us"] / 1000,
        latency_max_ms=raw["latency_max_us"] / 1000,
        socket_errors={k: int(errors[k]) for k in ("connect", "read", "write", "timeout")},
        status_errors=int(errors["status"]),
        statuses={str(k): int(v) for k, v in raw["statuses"].items()},
    )


@dataclass
class Wrk:
    exe: str
    threads: int
    timeout_s: float
    lua_dir: Path

    def run(
        self,
        url: str,
        *,
        connections: int,
        duration_s: float,
        headers: dict[str, str] | None = None,
        script: Path | None = None,
    ) -> WrkRun:
        if not url.startswith("http://127.0.0.1:"):
            raise BenchError(f"wrk runs on loopback only, not {url}")
        cmd = [
            self.exe,
            f"--threads={min(self.threads, connections)}",
            f"--connections={connections}",
            f"--duration={max(1, round(duration_s))}s",
            f"--timeout={self.timeout_s:g}s",
            f"--script={script or self.lua_dir / 'stats.lua'}",
        ]
        for k, v in (headers or {}).items():
            cmd.append(f"--header={k}: {v}")
        cmd.append(url)
        try:
            proc = subprocess.run(
                cmd, capture_output=True, text=True, timeout=duration_s + 60, check=False
            )
        except subprocess.TimeoutExpired as exc:
            raise BenchError(f"wrk did not finish: {' '.join(cmd)}") from exc
        if proc.returncode != 0:
            raise BenchError(f"wrk failed ({proc.returncode}): {proc.stderr or proc.stdout}")
        return parse_wrk(proc.stdout)


# -- processes ------------------------------------------------------------------------------
@contextlib.contextmanager
def spawn(cmd: Sequence[str], log: Path, *, name: str) -> Iterator[subprocess.Popen[bytes]]:
    """Run ``cmd`` (its own session, output to ``log``); stop it, however the block ends."""
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            list(cmd), stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
    try:
        yield proc
    finally:
        stop(proc, name)


def stop(proc: subprocess.Popen[bytes], name: str) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        print(f"  {name} ignored SIGTERM; killing its process group", file=sys.stderr)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # the group spawn() created for it
        proc.wait(timeout=5)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def http_get(url: str, headers: dict[str, str] | None = None, timeout: float = 10.0) -> bytes:
    req = urllib.request.Request(url, headers=headers or {})
    with urllib.request.urlopen(req, timeout=timeout) as resp:
        body: bytes = resp.read()
        if resp.status != 200:
            raise BenchError(f"GET {url}: status {resp.status}")
        return body


def wait_ready(url: str, proc: subprocess.Popen[bytes], log: Path, *, name: str) -> None:
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise BenchError(f"{name} exited ({proc.returncode}):\n{tail(log)}")
        try:
            http_get(url, timeout=2)
            return
        except (urllib.error.URLError, ConnectionError, TimeoutError, BenchError):
            time.sleep(0.1)
    raise BenchError(f"{name} did not answer {url} within 30 s:\n{tail(log)}")


def tail(path: Path, n: int = 4000) -> str:
    try:
        return path.read_text(errors="replace")[-n:]
    except OSError:
        return "(no log)"


def find_tool(name: str, *extra: str) -> str:
    for candidate in (shutil.which(name), *extra):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    raise BenchError(
        f"{name} not found: run scripts/bench-setup.sh (as root; it apt-gets nginx and wrk "
        "and pip-installs redbot into .venv)"
    )


def version_of(cmd: Sequence[str]) -> str:
    proc = subprocess.run(list(cmd), capture_output=True, text=True, check=False, timeout=10)
    return ((proc.stdout or "") + (proc.stderr or "")).strip().splitlines()[0]


# -- the store and nginx --------------------------------------------------------------------
@dataclass(frozen=True)
class Blobs:
    big: str
    small: str


def build_store(root: Path) -> Blobs:
    store = BlobStore(root)
    Catalogs(store).publish(SCENE, make_catalog(store, name=SCENE, widths=(16, 32)))
    rng = random.Random(5)  # issue 5; fixed bytes, fixed sha256
    return Blobs(big=store.put(rng.randbytes(BIG_SIZE)), small=store.put(rng.randbytes(SMALL_SIZE)))


def nginx_config(prefix: Path, www: Path, port: int) -> str:
    return f"""\
daemon off;
master_process on;
worker_processes 1;
pid {prefix}/nginx.pid;
error_log {prefix}/error.log warn;
events {{ worker_connections 4096; }}
http {{
    access_log off;
    sendfile on;
    tcp_nopush on;
    tcp_nodelay on;
    keepalive_timeout 75s;
    keepalive_requests 10000000;
    client_body_temp_path {prefix}/tmp/body;
    proxy_temp_path {prefix}/tmp/proxy;
    fastcgi_temp_path {prefix}/tmp/fastcgi;
    uwsgi_temp_path {prefix}/tmp/uwsgi;
    scgi_temp_path {prefix}/tmp/scgi;
    types {{ }}
    default_type application/octet-stream;
    server {{
        listen 127.0.0.1:{port};
        root {www};
        location /assets/ {{
            add_header Cache-Control "{IMMUTABLE}";
            add_header Access-Control-Allow-Origin "*";
            add_header Access-Control-Expose-Headers "{EXPOSE}";
        }}
    }}
}}
"""


def link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)
        dst.chmod(0o444)


# -- measurements ---------------------------------------------------------------------------
@dataclass
class Target:
    """One URL measured repeatedly: ``name`` is its row key, ``server`` who answers it."""

    name: str
    server: str
    path: str
    url: str
    headers: dict[str, str] = field(default_factory=dict)
    runs: list[WrkRun] = field(default_factory=list)

    def median(self) -> WrkRun:
        """The run whose requests/s is the median (the upper one of an even count)."""
        return sorted(self.runs, key=lambda r: r.rps)[len(self.runs) // 2]

    def summary(self) -> dict[str, Any]:
        med = self.median()
        return {
            "server": self.server,
            "path": self.path,
            "headers": self.headers,
            "rps_median": statistics.median(r.rps for r in self.runs),
            "bytes_per_s_median": statistics.median(r.bytes_per_s for r in self.runs),
            "rps_runs": [round(r.rps, 1) for r in self.runs],
            "latency_ms_of_median_run": med.latency_ms,
            "latency_max_ms_of_median_run": med.latency_max_ms,
            "errors_total": sum(r.socket_error_total + r.status_errors for r in self.runs),
        }


def check_blob(url: str, sha: str, size: int) -> None:
    body = http_get(url)
    if len(body) != size or hashlib.sha256(body).hexdigest() != sha:
        raise BenchError(f"GET {url}: {len(body)} bytes, not the {size}-byte blob {sha[:12]}")


def redbot(exe: str, url: str) -> dict[str, Any]:
    """REDbot's notes on ``url`` (its HAR output carries each note's level)."""
    proc = subprocess.run(
        [exe, "-o", "har", url], capture_output=True, text=True, timeout=120, check=False
    )
    if proc.returncode != 0:
        raise BenchError(f"redbot {url} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    har = json.loads(proc.stdout)
    notes: list[dict[str, str]] = []
    statuses: list[int] = []
    for entry in har["log"]["entries"]:
        statuses.append(int(entry["response"]["status"]))
        for m in entry.get("_red_messages", []):
            notes.append(
                {k: str(m.get(k, "")) for k in ("level", "note_id", "category", "summary")}
            )
    return {
        "status": statuses,
        "bad": [n for n in notes if n["level"] == "BAD"],
        "warn": [n for n in notes if n["level"] == "WARN"],
        "levels": {
            lv: sum(n["level"] == lv for n in notes)
            for lv in sorted({*(n["level"] for n in notes)})
        },
    }


def mix_requests(blobs: Blobs) -> list[tuple[str, dict[str, str]]]:
    """The long run's request cycle: every entry expects a 2xx answer."""
    scene = f"/scenes/{SCENE}"
    big, small = f"/assets/{blobs.big}", f"/assets/{blobs.small}"
    return [
        (scene, {}),
        (scene, CONTEXT_HEADERS),
        (small, {}),
        (f"{scene}?device=pixel-7&qtol=0.5&fps=30", {}),
        (small, {}),
        (scene, {**CONTEXT_HEADERS, **CLIENT_HINTS}),
        (small, {}),
        (big, {}),
        (scene, {"NeRF-FPS-Target": "120"}),
        (big, {"Range": "bytes=0-65535"}),
        (small, {"Range": "bytes=0-99,1000-1099"}),
        (small, {"Range": "bytes=-512"}),
    ]


# -- the report -----------------------------------------------------------------------------
def fmt_rps(x: float | None) -> str:
    return "—" if x is None else f"{x:,.0f} req/s"


def fmt_mbps(x: float | None) -> str:
    return "—" if x is None else f"{x / 1e6:,.1f} MB/s"


def fmt_ratio(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f} %"


def yes(ok: bool | None) -> str:
    return "—" if ok is None else ("yes" if ok else "**no**")


def busy_share(machine: dict[str, Any]) -> float:
    """The share of the run's CPU capacity that other processes and steal took."""
    capacity = float(machine["wall_s"]) * (machine["cpus"] or 1)
    return (float(machine["other_processes_cpu_s"]) + float(machine["steal_cpu_s"])) / capacity


def render_note(result: dict[str, Any]) -> str:
    rows = result["rows"]
    cfg = result["settings"]
    lines = [
        "# Server benchmark results (issue #5)",
        "",
        f"Command: `{result['command']}` (after `scripts/bench-setup.sh`).",
        "",
        f"Machine: {result['machine']['cpus']} CPU(s) ({result['machine']['cpu_model']}), "
        f"Linux {result['machine']['kernel']}, Python {result['machine']['python']}, "
        f"aiohttp {result['versions']['aiohttp']}; {result['versions']['nginx']}, "
        f"{result['versions']['wrk']}, REDbot {result['versions']['redbot']}. "
        f"The {result['machine']['cpus']} cores are SHARED by the server(s) and the load "
        f"generator (wrk, {result['settings']['threads']} thread(s), loopback only), so every "
        "figure is a lower bound of the server alone. nerfhub runs in origin mode, one process "
        "(`nerfhub serve --store STORE --no-access-log`); nginx has one worker, sendfile on, "
        "access log off, and serves the same files (hard links to the store's blobs) with the "
        "same immutable Cache-Control and CORS headers. The reference rows are a plain "
        "aiohttp app answering the same paths with `web.FileResponse` (same headers).",
        "",
        f"Throughput figures are the **median of {cfg['repeats']}** runs of "
        f"{cfg['short_duration_s']:g} s at {cfg['short_connections']} "
        "keep-alive connections (nerfhub and nginx alternating within each round, one warm-up "
        "run each first). Ratio = nerfhub ÷ nginx (of the medians), same file, same run; "
        "the median of the per-round ratios is "
        f"{fmt_ratio(result['figures']['blob_1mib_ratio_paired'])} (1 MiB) and "
        f"{fmt_ratio(result['figures']['blob_2kib_ratio_paired'])} (2 KiB). Quiet machine check: "
        f"other processes used {result['machine']['other_processes_cpu_s']:.1f} CPU s and the "
        f"hypervisor stole {result['machine']['steal_cpu_s']:.1f} CPU s of the run's "
        f"{result['machine']['wall_s']:.0f} s × {result['machine']['cpus']} CPUs"
        + (
            " — **not a quiet machine**: other work took CPU from the servers and wrk, so "
            "these figures are low and noisy."
            if busy_share(result["machine"]) > 0.05
            else " (a quiet machine)."
        ),
        "",
        "| figure | nerfhub | nginx | ratio | target | met? |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['figure']} | {r['nerfhub']} | {r['nginx']} | {r['ratio']} | {r['target']} "
            f"| {r['met']} |"
        )
    load = result["load"]
    lines += [
        "",
        f"Load run: {load['connections']} connections for {load['duration_s']:g} s against a "
        f"cycle of {len(load['mix'])} requests (manifests with no context, context headers, "
        "query parameters and Client Hints; the 2 KiB and 1 MiB blobs; a single range, a "
        "suffix range and a multi-range); errors = every non-2xx status + every socket error "
        f"(connect, read, write, timeout after {result['settings']['timeout_s']:g} s). "
        f"Statuses seen: {', '.join(f'{k} × {v:,}' for k, v in sorted(load['statuses'].items()))}.",
        "",
        "| latency (ms) | " + " | ".join(f"p{q:g}" for q in LATENCY_PERCENTILES) + " | max |",
        "|---|" + "---|" * (len(LATENCY_PERCENTILES) + 1),
    ]
    for name, t in result["throughput"].items():
        lat = t["latency_ms_of_median_run"]
        cells = " | ".join(f"{lat[f'p{q:g}']:.2f}" for q in LATENCY_PERCENTILES)
        lines.append(f"| {name} | {cells} | {t['latency_max_ms_of_median_run']:.2f} |")
    lat = load["latency_ms"]
    cells = " | ".join(f"{lat[f'p{q:g}']:.2f}" for q in LATENCY_PERCENTILES)
    lines.append(
        f"| load run, {load['connections']} conns | {cells} | {load['latency_max_ms']:.2f} |"
    )
    lines += ["", "## REDbot", ""]
    for name, rb in result["redbot"].items():
        bad = "; ".join(f"{n['note_id']} ({n['summary'].rstrip('.')})" for n in rb["bad"])
        warn = "; ".join(f"{n['note_id']} ({n['summary'].rstrip('.')})" for n in rb["warn"])
        lines.append(
            f"- **{name}** ({rb['server']}, `{rb['path']}`): BAD: {bad or 'none'}. "
            f"WARN: {warn or 'none'}."
        )
    if result["edge"]["measured"]:
        lines += [
            "",
            "Edge rows: `nerfhub serve --origin URL --cache-dir DIR --cache-size 256M "
            "--no-access-log` in front of the origin above, warmed with one GET per blob "
            "(the origin stays up, idle); ratios are against the same nginx.",
        ]
    if result["edge"]["note"]:
        lines += ["", f"Edge mode: {result['edge']['note']}"]
    return "\n".join(lines) + "\n"


# -- main -------------------------------------------------------------------------------------
def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    #: (default, --quick) for the options --quick shortens; an explicit value always wins
    presets = {
        "duration": (30.0, 3.0),
        "connections": (200, 50),
        "short_duration": (8.0, 3.0),
        "short_connections": (50, 20),
    }
    parser.add_argument("--duration", type=float, help="load run seconds (30; --quick 3)")
    parser.add_argument("--connections", type=int, help="load run connections (200; --quick 50)")
    parser.add_argument(
        "--short-duration", type=float, help="seconds of each throughput run (8; --quick 3)"
    )
    parser.add_argument(
        "--short-connections", type=int, help="throughput run connections (50; --quick 20)"
    )
    parser.add_argument("--repeats", type=int, default=3, help="throughput runs per figure (3)")
    parser.add_argument("--threads", type=int, default=1, help="wrk threads (1)")
    parser.add_argument("--timeout", type=float, default=2.0, help="wrk request timeout, s (2)")
    parser.add_argument(
        "--no-reference",
        dest="reference",
        action="store_false",
        help="skip the plain aiohttp FileResponse reference rows",
    )
    parser.add_argument("--quick", action="store_true", help="smoke check: short runs")
    parser.add_argument(
        "--write",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="write the results (default: yes, except with --quick)",
    )
    args = parser.parse_args()
    for name, (normal, quick) in presets.items():
        if getattr(args, name) is None:
            setattr(args, name, quick if args.quick else normal)
    if args.write is None:
        args.write = not args.quick
    if min(args.duration, args.short_duration) < 1 or min(args.connections, args.repeats) < 1:
        parser.error("durations must be ≥ 1 s, connections and repeats ≥ 1")
    # SIGTERM (a CI timeout, kill PID) unwinds like Ctrl-C, so the finally blocks stop the
    # servers; they run in sessions of their own and would not see a terminal's signal.
    signal.signal(signal.SIGTERM, _terminate)
    try:
        result = run(args)
    except BenchError as exc:
        print(f"bench_server.py: {exc}", file=sys.stderr)
        return 2
    if args.write:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(result, indent=2) + "\n")
        NOTE.parent.mkdir(parents=True, exist_ok=True)
        NOTE.write_text(render_note(result))
        print(f"wrote {RESULTS.relative_to(ROOT)} and {NOTE.relative_to(ROOT)}")
    else:
        print("results not written (--write writes them)")
    missed = [t for t, ok in result["targets"].items() if ok is False]
    if missed:
        print(f"targets missed: {', '.join(missed)}")
    return 1 if missed else 0


def run(args: argparse.Namespace) -> dict[str, Any]:
    wrk_exe = find_tool("wrk")
    nginx_exe = find_tool("nginx", "/usr/sbin/nginx")
    redbot_exe = find_tool("redbot", str(VENV_BIN / "redbot"))
    nerfhub_exe = find_tool("nerfhub", str(VENV_BIN / "nerfhub"))
    if (VENV_BIN / "nerfhub").exists():
        nerfhub_exe = str(VENV_BIN / "nerfhub")  # this interpreter's, not another's on PATH
    versions = {
        "nginx": version_of([nginx_exe, "-v"]).replace("nginx version: ", ""),
        "wrk": version_of([wrk_exe, "--version"]).split(" [")[0],
        "redbot": importlib.metadata.version("redbot"),
        "aiohttp": importlib.metadata.version("aiohttp"),
        "nerfhub": importlib.metadata.version("nerfhub"),
    }
    has_edge = importlib.util.find_spec("nerfhub.server.edge") is not None
    idle_busy = busy_fraction()
    if idle_busy > 0.2:
        print(
            f"warning: the CPUs are {100 * idle_busy:.0f} % busy before the benchmark starts: "
            "other work shares them, the figures will be low and noisy",
            file=sys.stderr,
        )
    cpu_before, own_before, wall_before = cpu_stat(), own_cpu_s(), time.monotonic()

    with tempfile.TemporaryDirectory(prefix="nerfhub-bench-") as tmp_name:
        tmp = Path(tmp_name)
        tmp.chmod(0o755)  # nginx's worker (nobody, when run as root) reads under it
        blobs = build_store(tmp / "store")
        store = BlobStore(tmp / "store")
        www = tmp / "www"
        (www / "assets").mkdir(parents=True)
        for sha in (blobs.big, blobs.small):
            link_or_copy(store.path(sha), www / "assets" / sha)
        for p in (www, www / "assets"):
            p.chmod(0o755)
        prefix = tmp / "nginx"
        (prefix / "tmp").mkdir(parents=True)
        lua = tmp / "lua"
        lua.mkdir()
        (lua / "stats.lua").write_text(LUA_STATS)
        mix = mix_requests(blobs)
        (lua / "mix.lua").write_text(lua_mix(mix))
        wrk = Wrk(wrk_exe, args.threads, args.timeout, lua)

        origin_port, nginx_port, edge_port, ref_port = (free_port() for _ in range(4))
        (prefix / "nginx.conf").write_text(nginx_config(prefix, www, nginx_port))
        origin = f"http://127.0.0.1:{origin_port}"
        ngx = f"http://127.0.0.1:{nginx_port}"
        edge = f"http://127.0.0.1:{edge_port}"
        ref = f"http://127.0.0.1:{ref_port}"
        env_note = ""

        with contextlib.ExitStack() as stack:
            print(f"nerfhub serve (origin) on :{origin_port}, nginx on :{nginx_port}")
            p_origin = stack.enter_context(
                spawn(
                    [
                        nerfhub_exe,
                        "serve",
                        "--store",
                        str(tmp / "store"),
                        "--port",
                        str(origin_port),
                        "--no-access-log",
                    ],
                    tmp / "origin.log",
                    name="nerfhub serve",
                )
            )
            p_nginx = stack.enter_context(
                spawn(
                    [
                        nginx_exe,
                        "-p",
                        str(prefix),
                        "-c",
                        str(prefix / "nginx.conf"),
                        "-e",
                        str(prefix / "error.log"),
                    ],
                    tmp / "nginx.out",
                    name="nginx",
                )
            )
            p_ref = None
            if args.reference:
                p_ref = stack.enter_context(
                    spawn(
                        [sys.executable, "-c", REFERENCE_APP, str(ref_port), str(www)],
                        tmp / "reference.log",
                        name="aiohttp FileResponse",
                    )
                )
            wait_ready(f"{origin}/healthz", p_origin, tmp / "origin.log", name="nerfhub serve")
            if p_ref is not None:
                wait_ready(f"{ref}/healthz", p_ref, tmp / "reference.log", name="FileResponse")
            for sha, size in ((blobs.big, BIG_SIZE), (blobs.small, SMALL_SIZE)):
                wait_ready(f"{ngx}/assets/{sha}", p_nginx, prefix / "error.log", name="nginx")
                check_blob(f"{origin}/assets/{sha}", sha, size)
                check_blob(f"{ngx}/assets/{sha}", sha, size)
                if p_ref is not None:
                    check_blob(f"{ref}/assets/{sha}", sha, size)
            manifest = json.loads(http_get(f"{origin}/scenes/{SCENE}", CONTEXT_HEADERS))
            print(f"manifest: variant {manifest['variant']['id']} ({manifest['decision']['rule']})")

            edge_ok = False
            if has_edge:
                try:
                    p_edge = stack.enter_context(
                        spawn(
                            [
                                nerfhub_exe,
                                "serve",
                                "--origin",
                                origin,
                                "--cache-dir",
                                str(tmp / "edge-cache"),
                                "--cache-size",
                                "256M",
                                "--port",
                                str(edge_port),
                                "--no-access-log",
                            ],
                            tmp / "edge.log",
                            name="nerfhub serve (edge)",
                        )
                    )
                    wait_ready(f"{edge}/healthz", p_edge, tmp / "edge.log", name="edge")
                    for sha, size in ((blobs.big, BIG_SIZE), (blobs.small, SMALL_SIZE)):
                        check_blob(f"{edge}/assets/{sha}", sha, size)  # the warming GET
                        check_blob(f"{edge}/assets/{sha}", sha, size)  # now from its cache
                    edge_ok = True
                    print(f"edge on :{edge_port}, warmed")
                except (BenchError, urllib.error.URLError, OSError) as exc:
                    env_note = f"the edge could not be measured: {str(exc)[:500]}"
                    print(f"  {env_note}", file=sys.stderr)
            else:
                env_note = "nerfhub.server.edge is not importable here; edge rows skipped."
                print(env_note)

            # -- REDbot ------------------------------------------------------------------
            checks = {
                "manifest": f"/scenes/{SCENE}",
                "manifest (query context)": f"/scenes/{SCENE}?device=pixel-7&qtol=1&fps=60",
                "asset 1 MiB": f"/assets/{blobs.big}",
                "asset 2 KiB": f"/assets/{blobs.small}",
            }
            red: dict[str, Any] = {}
            for name, path in checks.items():
                red[name] = {"path": path, "server": "nerfhub"} | redbot(redbot_exe, origin + path)
            if edge_ok:
                for name in ("manifest", "asset 2 KiB"):
                    red[f"edge {name}"] = {"path": checks[name], "server": "edge"} | redbot(
                        redbot_exe, edge + checks[name]
                    )
            for name, rb in red.items():
                print(f"redbot {name}: {rb['levels']}; BAD: {[n['summary'] for n in rb['bad']]}")

            # -- throughput: repeated, alternating, medians --------------------------------
            big, small = f"/assets/{blobs.big}", f"/assets/{blobs.small}"
            scene = f"/scenes/{SCENE}"
            targets = [
                Target("manifest", "nerfhub", scene, origin + scene),
                Target("manifest+ctx", "nerfhub", scene, origin + scene, dict(CONTEXT_HEADERS)),
                Target("1MiB", "nerfhub", big, origin + big),
                Target("1MiB", "nginx", big, ngx + big),
                Target("2KiB", "nerfhub", small, origin + small),
                Target("2KiB", "nginx", small, ngx + small),
            ]
            if p_ref is not None:
                targets += [
                    Target("1MiB", "fileresponse", big, ref + big),
                    Target("2KiB", "fileresponse", small, ref + small),
                ]
            if edge_ok:
                targets += [
                    Target("1MiB", "edge", big, edge + big),
                    Target("2KiB", "edge", small, edge + small),
                ]
            warm_s = 1.0 if args.quick else 2.0
            for t in targets:
                wrk.run(
                    t.url, connections=args.short_connections, duration_s=warm_s, headers=t.headers
                )
            for rnd in range(args.repeats):
                for t in targets:
                    r = wrk.run(
                        t.url,
                        connections=args.short_connections,
                        duration_s=args.short_duration,
                        headers=t.headers,
                    )
                    t.runs.append(r)
                    errs = r.socket_error_total + r.status_errors
                    print(
                        f"  round {rnd + 1} {t.name:13} {t.server:8} {r.rps:10,.0f} req/s "
                        f"{r.bytes_per_s / 1e6:9,.1f} MB/s  p99 {r.latency_ms['p99']:7.2f} ms"
                        + (f"  ERRORS {errs}" if errs else "")
                    )

            # -- the long run ---------------------------------------------------------------
            print(f"load: {args.connections} connections × {args.duration:g} s, mixed requests")
            load_run = wrk.run(
                origin + scene,
                connections=args.connections,
                duration_s=args.duration,
                script=lua / "mix.lua",
            )
            non2xx = sum(v for k, v in load_run.statuses.items() if not 200 <= int(k) < 300)
            answered = sum(load_run.statuses.values())
            for proc, name in ((p_origin, "nerfhub serve"), (p_nginx, "nginx")):
                if proc.poll() is not None:
                    raise BenchError(f"{name} died during the benchmark ({proc.returncode})")

    # -- figures --------------------------------------------------------------------------
    # CPU seconds the rest of the machine used meanwhile (busy user+system time minus this
    # process's and its waited children's), and the hypervisor's steal: a quiet machine
    # shows ~0 for both
    cpu_after, wall_s = cpu_stat(), time.monotonic() - wall_before
    foreign_s = (cpu_after["busy"] - cpu_before["busy"]) - (own_cpu_s() - own_before)
    steal_s = cpu_after["steal"] - cpu_before["steal"]
    by = {(t.name, t.server): t for t in targets}

    def rps(name: str, server: str) -> float | None:
        t = by.get((name, server))
        return None if t is None else statistics.median(r.rps for r in t.runs)

    def bps(name: str, server: str) -> float | None:
        t = by.get((name, server))
        return None if t is None else statistics.median(r.bytes_per_s for r in t.runs)

    def ratio(a: float | None, b: float | None) -> float | None:
        return None if a is None or not b else a / b

    def paired(name: str, server: str) -> float | None:
        """The median of the per-round ratios (each round runs both within seconds)."""
        a, b = by.get((name, server)), by.get((name, "nginx"))
        if a is None or b is None:
            return None
        return statistics.median(x.rps / y.rps for x, y in zip(a.runs, b.runs, strict=True))

    man, man_ctx = rps("manifest", "nerfhub"), rps("manifest+ctx", "nerfhub")
    big_ratio = ratio(rps("1MiB", "nerfhub"), rps("1MiB", "nginx"))
    small_ratio = ratio(rps("2KiB", "nerfhub"), rps("2KiB", "nginx"))
    load_errors = load_run.socket_error_total + non2xx
    red_bad = sum(len(rb["bad"]) for rb in red.values())
    throughput_errors = sum(r.socket_error_total + r.status_errors for t in targets for r in t.runs)
    targets_met: dict[str, bool | None] = {
        "manifest_rps_ge_3000": man is not None and man >= TARGET_MANIFEST_RPS,
        "manifest_ctx_rps_ge_3000": man_ctx is not None and man_ctx >= TARGET_MANIFEST_RPS,
        "blob_1mib_ge_70pct_nginx": big_ratio is not None and big_ratio >= TARGET_BIG_RATIO,
        "load_zero_errors": load_errors == 0 and answered > 0,
        "throughput_runs_zero_errors": throughput_errors == 0,
        "redbot_no_bad": red_bad == 0,
    }

    rows: list[dict[str, str]] = [
        {
            "figure": "`GET /scenes/demo`, no context",
            "nerfhub": fmt_rps(man),
            "nginx": "—",
            "ratio": "—",
            "target": "≥ 3,000 req/s",
            "met": yes(targets_met["manifest_rps_ge_3000"]),
        },
        {
            "figure": "`GET /scenes/demo`, NeRF-* context headers",
            "nerfhub": fmt_rps(man_ctx),
            "nginx": "—",
            "ratio": "—",
            "target": "≥ 3,000 req/s",
            "met": yes(targets_met["manifest_ctx_rps_ge_3000"]),
        },
    ]
    for label, key, target, met in (
        ("1 MiB blob", "1MiB", "≥ 70 % of nginx", targets_met["blob_1mib_ge_70pct_nginx"]),
        ("2 KiB blob", "2KiB", "reported (aiohttp FileResponse: ~7 %)", None),
    ):
        rows.append(
            {
                "figure": f"{label}, requests/s",
                "nerfhub": fmt_rps(rps(key, "nerfhub")),
                "nginx": fmt_rps(rps(key, "nginx")),
                "ratio": fmt_ratio(ratio(rps(key, "nerfhub"), rps(key, "nginx"))),
                "target": target,
                "met": yes(met),
            }
        )
        rows.append(
            {
                "figure": f"{label}, bytes/s (headers included)",
                "nerfhub": fmt_mbps(bps(key, "nerfhub")),
                "nginx": fmt_mbps(bps(key, "nginx")),
                "ratio": fmt_ratio(ratio(bps(key, "nerfhub"), bps(key, "nginx"))),
                "target": "—",
                "met": "—",
            }
        )
    if args.reference:
        for label, key in (("1 MiB blob", "1MiB"), ("2 KiB blob", "2KiB")):
            rows.append(
                {
                    "figure": f"{label}, plain aiohttp `FileResponse` (reference), requests/s",
                    "nerfhub": fmt_rps(rps(key, "fileresponse")),
                    "nginx": fmt_rps(rps(key, "nginx")),
                    "ratio": fmt_ratio(ratio(rps(key, "fileresponse"), rps(key, "nginx"))),
                    "target": "— (issue 5 quotes 80-95 % / ~7 %)",
                    "met": "—",
                }
            )
    if edge_ok:
        for label, key in (("1 MiB blob", "1MiB"), ("2 KiB blob", "2KiB")):
            rows.append(
                {
                    "figure": f"{label} through the edge (warm), requests/s",
                    "nerfhub": f"{fmt_rps(rps(key, 'edge'))}, {fmt_mbps(bps(key, 'edge'))}",
                    "nginx": fmt_rps(rps(key, "nginx")),
                    "ratio": fmt_ratio(ratio(rps(key, "edge"), rps(key, "nginx"))),
                    "target": "— (extra)",
                    "met": "—",
                }
            )
    rows += [
        {
            "figure": f"{args.connections} connections × {args.duration:g} s, mix: errors "
            "(non-2xx + socket)",
            "nerfhub": f"{load_errors} of {load_run.requests:,} ({load_run.rps:,.0f} req/s)",
            "nginx": "—",
            "ratio": "—",
            "target": "0",
            "met": yes(targets_met["load_zero_errors"]),
        },
        {
            "figure": f"{args.connections} connections × {args.duration:g} s, mix: p99 latency",
            "nerfhub": f"{load_run.latency_ms['p99']:.1f} ms (p50 "
            f"{load_run.latency_ms['p50']:.1f} ms)",
            "nginx": "—",
            "ratio": "—",
            "target": "reported",
            "met": "—",
        },
        {
            "figure": "REDbot BAD notes (manifest ×2, assets ×2"
            + (", edge manifest and asset)" if edge_ok else ")"),
            "nerfhub": str(red_bad),
            "nginx": "—",
            "ratio": "—",
            "target": "0",
            "met": yes(targets_met["redbot_no_bad"]),
        },
    ]

    command = " ".join(["python benchmarks/bench_server.py", *sys.argv[1:]])
    load = {
        "connections": args.connections,
        "duration_s": args.duration,
        "mix": [{"path": p, "headers": h} for p, h in mix],
        "requests": load_run.requests,
        "responses_tallied": answered,
        "rps": load_run.rps,
        "bytes_per_s": load_run.bytes_per_s,
        "statuses": load_run.statuses,
        "non_2xx": non2xx,
        "socket_errors": load_run.socket_errors,
        "errors_total": load_errors,
        "latency_ms": load_run.latency_ms,
        "latency_mean_ms": load_run.latency_mean_ms,
        "latency_max_ms": load_run.latency_max_ms,
    }
    result: dict[str, Any] = {
        "benchmark": "server",
        "command": command,
        "quick": args.quick,
        "settings": {
            "threads": args.threads,
            "timeout_s": args.timeout,
            "repeats": args.repeats,
            "short_duration_s": args.short_duration,
            "short_connections": args.short_connections,
            "blob_sizes": {"big": BIG_SIZE, "small": SMALL_SIZE},
            "blobs": asdict(blobs),
            "context_headers": CONTEXT_HEADERS,
            "nginx": "worker_processes 1, sendfile on, tcp_nopush on, access_log off",
        },
        "machine": {
            "cpus": os.cpu_count(),
            "cpu_model": cpu_model(),
            "kernel": platform.release(),
            "python": platform.python_version(),
            "note": "server(s) and wrk share the same CPUs on loopback; figures are medians",
            "busy_before_start": round(idle_busy, 3),
            "wall_s": round(wall_s, 1),
            "other_processes_cpu_s": round(foreign_s, 1),
            "steal_cpu_s": round(steal_s, 1),
        },
        "versions": versions,
        "targets": targets_met,
        "figures": {
            "manifest_rps": man,
            "manifest_ctx_rps": man_ctx,
            "blob_1mib_rps": {s: rps("1MiB", s) for s in SERVERS},
            "blob_1mib_bytes_per_s": {s: bps("1MiB", s) for s in SERVERS},
            "blob_1mib_ratio": big_ratio,
            "blob_2kib_rps": {s: rps("2KiB", s) for s in SERVERS},
            "blob_2kib_bytes_per_s": {s: bps("2KiB", s) for s in SERVERS},
            "blob_2kib_ratio": small_ratio,
            "blob_1mib_ratio_paired": paired("1MiB", "nerfhub"),
            "blob_2kib_ratio_paired": paired("2KiB", "nerfhub"),
            "fileresponse_1mib_ratio": ratio(rps("1MiB", "fileresponse"), rps("1MiB", "nginx")),
            "fileresponse_2kib_ratio": ratio(rps("2KiB", "fileresponse"), rps("2KiB", "nginx")),
            "edge_1mib_ratio": ratio(rps("1MiB", "edge"), rps("1MiB", "nginx")),
            "edge_2kib_ratio": ratio(rps("2KiB", "edge"), rps("2KiB", "nginx")),
            "load_errors": load_errors,
            "load_p99_ms": load_run.latency_ms["p99"],
            "redbot_bad": red_bad,
        },
        "throughput": {f"{t.name} {t.server}": t.summary() for t in targets},
        "load": load,
        "redbot": red,
        "edge": {"measured": edge_ok, "note": env_note},
        "rows": rows,
    }
    print()
    for row in rows:
        print(
            f"{row['figure']:62} {row['nerfhub']:>30} {row['nginx']:>14} {row['ratio']:>8}  "
            f"{row['met']}"
        )
    return result


def cpu_stat() -> dict[str, float]:
    """Machine-wide CPU seconds from /proc/stat: busy (user + nice + system) and steal."""
    hz = os.sysconf("SC_CLK_TCK")
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return {"busy": 0.0, "steal": 0.0}
    v = [int(x) / hz for x in fields]
    return {"busy": v[0] + v[1] + v[2], "steal": v[7] if len(v) > 7 else 0.0}


def own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def busy_fraction(sample_s: float = 1.0) -> float:
    """How busy the CPUs are right now (all of them, 0..1)."""
    a, t0 = cpu_stat(), time.monotonic()
    time.sleep(sample_s)
    b, t1 = cpu_stat(), time.monotonic()
    return (b["busy"] - a["busy"]) / ((t1 - t0) * (os.cpu_count() or 1))


def _terminate(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


if __name__ == "__main__":
    sys.exit(main())
