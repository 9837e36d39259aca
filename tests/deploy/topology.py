"""The CDN topology of docs/deploy.md on loopback: processes the tests start and stop.

One origin (``nerfhub serve --store``), edges (``nerfhub serve --origin``) and Varnish
(``varnishd`` with the committed ``deploy/varnish/nerfhub.vcl``; only ``backends.vcl`` is
written per run, with the edges' free ports). Every process runs in the foreground with its
output in a log file under the run's folder, and is stopped (SIGTERM, then SIGKILL) at
teardown; nothing touches a system service.

Standard library only, blocking: the fixtures are synchronous, the tests talk HTTP to the
ports (aiohttp or :func:`request`).
"""

from __future__ import annotations

import http.client
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
VCL_DIR = REPO / "deploy" / "varnish"
TOKEN = "deploy-test-admin-token-0123456789"
VARNISHD = shutil.which("varnishd") or (
    "/usr/sbin/varnishd" if Path("/usr/sbin/varnishd").exists() else None
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Response:
    status: int
    headers: dict[str, str]
    body: bytes

    def json(self) -> Any:
        return json.loads(self.body)


def request(
    port: int,
    path: str,
    method: str = "GET",
    headers: Mapping[str, str] | None = None,
    body: bytes | None = None,
    timeout: float = 30.0,
    source: str | None = None,
) -> Response:
    """One HTTP/1.1 request to 127.0.0.1:``port`` (``source``: the local address to use)."""
    conn = http.client.HTTPConnection(
        "127.0.0.1", port, timeout=timeout, source_address=(source, 0) if source else None
    )
    try:
        conn.request(method, path, body=body, headers=dict(headers or {}))
        resp = conn.getresponse()
        data = resp.read()
        return Response(resp.status, {k.lower(): v for k, v in resp.getheaders()}, data)
    finally:
        conn.close()


@dataclass
class Service:
    """One process of the topology."""

    name: str
    argv: list[str]
    port: int
    log: Path
    env: dict[str, str] = field(default_factory=dict)
    proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, ready: str = "/healthz", timeout: float = 60.0) -> Service:
        return self.spawn().wait_ready(ready, timeout)

    def spawn(self) -> Service:
        with open(self.log, "ab") as out:
            self.proc = subprocess.Popen(
                self.argv,
                stdout=out,
                stderr=subprocess.STDOUT,
                env={**os.environ, **self.env},
                cwd=REPO,
                start_new_session=True,
            )
        return self

    def wait_ready(self, ready: str = "/healthz", timeout: float = 60.0) -> Service:
        assert self.proc is not None
        deadline = time.monotonic() + timeout
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"{self.name} exited ({self.proc.returncode}): {self.tail()}")
            try:
                if request(self.port, ready, timeout=2).status == 200:
                    return self
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"{self.name} not ready in {timeout} s: {self.tail()}")
            time.sleep(0.05)

    def tail(self, n: int = 3000) -> str:
        try:
            return self.log.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    def kill9(self) -> None:
        """SIGKILL, as a crash would: no cleanup runs."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.kill9()

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


def nerfhub_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "nerfhub", "serve", "--no-access-log", *args]


def origin_service(run: Path, store: Path, port: int | None = None) -> Service:
    port = port or free_port()
    return Service(
        "origin",
        nerfhub_argv("--store", str(store), "--port", str(port)),
        port,
        run / "origin.log",
        env={"NERFHUB_ADMIN_TOKEN": TOKEN},
    )


def edge_service(
    run: Path, name: str, origin_url: str, cache_size: str = "64M", port: int | None = None
) -> Service:
    port = port or free_port()
    return Service(
        name,
        nerfhub_argv(
            "--origin",
            origin_url,
            "--cache-dir",
            str(run / name),
            "--cache-size",
            cache_size,
            "--port",
            str(port),
        ),
        port,
        run / f"{name}.log",
        env={"NERFHUB_ADMIN_TOKEN": TOKEN, "NERFHUB_ORIGIN_TOKEN": TOKEN},
    )


def backends_vcl(edges: list[Service], purgers: tuple[str, ...] = ("127.0.0.1", "::1")) -> str:
    """deploy/varnish/backends.vcl for these edges (same probes, free ports)."""
    out = []
    for i, edge in enumerate(edges, 1):
        out.append(
            f"""backend edge{i} {{
    .host = "127.0.0.1";
    .port = "{edge.port}";
    .connect_timeout = 2s;
    .first_byte_timeout = 35s;
    .between_bytes_timeout = 35s;
    .probe = {{
        .url = "/healthz";
        .interval = 1s;
        .timeout = 1s;
        .window = 3;
        .threshold = 2;
        .initial = 2;
    }}
}}
"""
        )
    acl = "".join(f'    "{a}";\n' for a in purgers)
    adds = "".join(f"    edges.add_backend(edge{i});\n" for i in range(1, len(edges) + 1))
    out.append(f"acl purgers {{\n{acl}}}\n")
    out.append(
        f"sub vcl_init {{\n    new edges = directors.shard();\n{adds}    edges.reconfigure();\n}}\n"
    )
    return "\n".join(out)


def varnish_service(
    run: Path, edges: list[Service], purgers: tuple[str, ...] = ("127.0.0.1", "::1")
) -> Service:
    """varnishd in the foreground on a free port, its working dir under ``run``."""
    if VARNISHD is None:
        raise RuntimeError("varnishd is not installed")
    port = free_port()
    conf = run / "varnish-conf"
    conf.mkdir(exist_ok=True)
    (conf / "backends.vcl").write_text(backends_vcl(edges, purgers))
    argv = [
        VARNISHD,
        "-F",
        "-j",
        "none",  # no privilege separation: the test's own user owns everything
        "-n",
        str(run / "varnish"),
        "-a",
        f"127.0.0.1:{port}",
        "-T",
        "127.0.0.1:0",
        "-p",
        f"vcl_path={conf}:{VCL_DIR}",
        "-f",
        str(VCL_DIR / "nerfhub.vcl"),
        "-s",
        "malloc,64m",
        "-p",
        "thread_pools=1",
        "-p",
        "thread_pool_min=10",
        "-p",
        "thread_pool_max=500",
    ]
    return Service("varnish", argv, port, run / "varnish.log")


def varnish_counters(run: Path) -> dict[str, int]:
    """MAIN.* counters of the run's varnishd (``varnishstat -1 -j``)."""
    out = subprocess.run(
        [
            shutil.which("varnishstat") or "/usr/bin/varnishstat",
            "-n",
            str(run / "varnish"),
            "-1",
            "-j",
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=30,
    ).stdout
    doc = json.loads(out)
    counters = doc.get("counters", doc)
    return {
        k.removeprefix("MAIN."): int(v["value"])
        for k, v in counters.items()
        if isinstance(v, dict) and k.startswith("MAIN.") and "value" in v
    }


@dataclass
class Topology:
    run: Path
    origin: Service
    edges: list[Service]
    varnish: Service
    #: the throttling proxy between the edges and the origin, when asked for
    proxy: Service | None = None

    @property
    def services(self) -> list[Service]:
        return [self.varnish, *self.edges, *([self.proxy] if self.proxy else []), self.origin]

    def admin(self, service: Service, path: str, body: object | None = None) -> Response:
        headers = {"Authorization": f"Bearer {TOKEN}"}
        if body is None:
            return request(service.port, path, headers=headers)
        headers["Content-Type"] = "application/json"
        return request(service.port, path, "POST", headers, json.dumps(body).encode())

    def throttle(self, bps: int) -> None:
        """Pace the proxy's blob transfers to ``bps`` bytes/s (0: unpaced)."""
        assert self.proxy is not None
        body = json.dumps({"bps": bps}).encode()
        resp = request(
            self.proxy.port, "/_throttle", "POST", {"Content-Type": "application/json"}, body
        )
        assert resp.status == 200


def proxy_service(run: Path, upstream: Service, bps: int) -> Service:
    port = free_port()
    argv = [sys.executable, "-m", "tests.deploy.slow_origin", upstream.url, str(port), str(bps)]
    return Service("proxy", argv, port, run / "proxy.log")


@contextmanager
def topology(
    run: Path, store: Path, edges: int = 2, proxy_bps: int | None = None
) -> Iterator[Topology]:
    """Origin, ``edges`` edges and Varnish, started in order and stopped in reverse.

    ``proxy_bps``: the edges pull through a throttling proxy (:mod:`tests.deploy.slow_origin`)
    paced to that many bytes/s.
    """
    run.mkdir(parents=True, exist_ok=True)
    origin = origin_service(run, store)
    started: list[Service] = []
    try:
        started.append(origin.start())
        upstream = origin
        proxy = None
        if proxy_bps is not None:
            proxy = proxy_service(run, origin, proxy_bps)
            started.append(proxy.start())
            upstream = proxy
        nodes = [edge_service(run, f"edge{i}", upstream.url) for i in range(1, edges + 1)]
        for node in nodes:
            started.append(node.spawn())
        for node in nodes:
            node.wait_ready()
        varnish = varnish_service(run, nodes)
        started.append(varnish.start(timeout=90))
        yield Topology(run, origin, nodes, varnish, proxy)
    finally:
        for s in reversed(started):
            s.stop()
