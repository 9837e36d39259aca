"""``nerfhub bench e2e --quick`` end to end (issue 7): its own server and Chromium on the
small trained store, then the structure of e2e.json, positive latencies and bytes, the
headline, the plots and the report; and, without a browser, how ``points`` reports the
fps of the networks whose loads skip the 5 s window."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from nerfhub.offline.evaluate.e2e import (
    FPS_GROUPS,
    MEASURED_DEVICE,
    Device,
    SceneRun,
    analysis,
    contexts,
    headline,
    network_arg,
    points,
    report_md,
    targets,
)


def _load(net: str, kind: str, variant: str, width: int, fps: float | None) -> dict[str, Any]:
    """A load as ``run_scene`` records it (less the frame)."""
    return {
        "variant": variant,
        "width": width,
        "bytes": 1000 if kind == "pinned" else 400,
        "latency_ms": 900.0 if net == "10" else 300.0,
        "parts": {"manifest_ms": 20.0, "download_ms": 200.0, "decode_ms": 50.0, "render_ms": 30.0},
        "network_ms": 210.0,
        "fps_events": [] if fps is None else [fps],
        "fps": fps,
        "psnr_ref_db": 30.0,
        "ssim_ref": 0.95,
        "network": net,
        "rep": 0,
        "kind": kind,
    }


SWEEP = "paper-equivalent"


def _run(networks: tuple[str, ...] = ("10", SWEEP)) -> SceneRun:
    """A scene run on ``networks`` whose measured class negotiates ``w64`` and simulated class
    ``w16``; only the sweep network's loads of ``w64`` and of the baseline have fps."""
    lut = {"synthetic": {16: 40.0, 64: 10.0}}
    sim = Device("sim", "a LUT", simulated=True, source="test", tables=lut)
    dev = Device(MEASURED_DEVICE, "this machine's Chromium", simulated=False)
    conds = {"10": (10.0, 80.0), SWEEP: (8.0, 10.0), "550": (550.0, 10.0)}
    run = SceneRun(
        name="s",
        store=Path("store"),
        catalog={"scene": {"type": "synthetic"}, "baseline": {"size_bytes": 1000}},
        networks={n: conds[n] for n in networks},
        devices=[dev, sim],
        contexts=contexts(quick=True),
        reps=1,
        reference={"variant": "w64", "psnr_db": 31.0, "view": ["test", 0]},
    )
    for ctx in run.contexts:
        run.negotiation[f"{dev.id}/{ctx.name}"] = {"variant": "w64", "width": 64, "rule": "r"}
        run.negotiation[f"{sim.id}/{ctx.name}"] = {"variant": "w16", "width": 16, "rule": "r"}
    for net in networks:
        # the sweep network: the measured class's variant and the baseline have their window;
        # another network: every load ends at the first frame
        on = net == run.sweep_net
        run.loads += [
            _load(net, "negotiated", "w64", 64, 12.0 if on else None),
            _load(net, "negotiated", "w16", 16, None),
            _load(net, "pinned", "baseline", 16, 20.0 if on else None),
        ]
        if on:
            run.loads += [
                _load(net, "negotiated", "w64", 64, 14.0),
                _load(net, "pinned", "baseline", 16, 22.0),
            ]
    return run


def _doc(run: SceneRun) -> dict[str, Any]:
    """The parts of e2e.json that ``report_md`` reads, as ``cmd_bench_e2e`` makes them."""
    rows = points(run)
    head = headline(run, rows)
    where = analysis(head, rows, run)
    scene = {
        "name": run.name,
        "store": str(run.store),
        "baseline_bytes": 1000,
        "reference": run.reference,
        "ground_truth": None,
        "sweep_network": run.sweep_net,
        "targets": targets(run, rows, head, where),
        "analysis": where,
        "training": None,
        "points": rows,
        "plots": [],
    }
    return {
        "generated": "now",
        "command": "nerfhub bench e2e",
        "machine": {},
        "networks": run.networks,
        "devices": [],
        "headline": {run.name: head},
        "scenes": [scene],
    }


def test_points_reuse_the_sweep_networks_fps() -> None:
    run = _run()
    assert run.sweep_net == SWEEP
    dev, sim = run.devices
    rows = points(run)
    row = {(r["device"], r["context"], r["network"]): r for r in rows}
    here, there = row[(dev.id, "default", SWEEP)], row[(dev.id, "default", "10")]
    assert here["fps_network"] == there["fps_network"] == SWEEP
    assert here["nerfhub"]["fps"] == {"median": 13.0, "min": 12.0, "max": 14.0, "n": 2}
    assert here["baseline"]["fps"] == {"median": 21.0, "min": 20.0, "max": 22.0, "n": 2}
    assert there["nerfhub"]["fps"] == here["nerfhub"]["fps"]
    assert there["baseline"]["fps"] == here["baseline"]["fps"]
    # everything but fps stays the row's own network's
    assert there["nerfhub"]["latency_ms"] == {"median": 900.0, "min": 900.0, "max": 900.0, "n": 1}
    assert here["nerfhub"]["latency_ms"]["median"] == 300.0
    # only the default context is on the other network
    assert (dev.id, "tol-2", SWEEP) in row
    assert (dev.id, "tol-2", "10") not in row
    # a simulated class's fps is its LUT's on every network
    for net in (SWEEP, "10"):
        s = row[(sim.id, "default", net)]
        assert s["fps_network"] is None
        assert s["nerfhub"]["fps"]["median"] == 40.0
        assert s["baseline"]["fps"]["median"] == 40.0
        assert s["nerfhub"]["render_ms"]["median"] == pytest.approx(25.0)
    head = headline(run, rows)  # the measured class affords the widest MLP here
    assert head["10"]["fps"] == head[SWEEP]["fps"] == 13.0
    assert head["10"]["baseline_fps"] == head[SWEEP]["baseline_fps"] == 21.0
    assert head["10"]["fps_network"] == SWEEP
    fps_checks = [
        t for t in targets(run, rows, head, analysis(head, rows, run)) if "fps at" in t["check"]
    ]
    assert [t["measured"] for t in fps_checks] == ["13.0 (baseline 21.0)", "40.0 (baseline 40.0)"]


def test_the_fps_window_runs_for_the_contexts_that_report_fps() -> None:
    run = _run()
    dev = run.devices[0]
    # the measured class: w64 by default, w48 at 2 dB; the simulated class w16 everywhere
    run.negotiation[f"{dev.id}/tol-2"] = {"variant": "w48", "width": 48, "rule": "r"}
    assert run.measured_fps_needed("baseline")
    assert run.measured_fps_needed("w64")  # the default context (Fig. 15, the headline)
    assert not run.measured_fps_needed("w48")  # the tolerance sweep only (Fig. 18: no fps)
    assert not run.measured_fps_needed("w16")  # a simulated class's fps is its LUT's
    # a variant the tolerance sweep shares with a context that reports fps keeps its window
    run.negotiation[f"{dev.id}/tol-2"] = {"variant": "w64", "width": 64, "rule": "r"}
    assert run.measured_fps_needed("w64")
    full = {c.name: c.groups for c in contexts(quick=False)}
    no_fps = {n for n, groups in full.items() if not set(groups) & set(FPS_GROUPS)}
    assert no_fps == {"tol-0.5", "tol-1", "tol-2"}


def test_the_headline_class_is_the_widest_that_meets_the_fps_target() -> None:
    run = _run()
    dev, sim = run.devices
    rows = points(run)
    # neither says whether its width meets the target: the wider critical width
    assert headline(run, rows)[SWEEP]["device"] == dev.id
    # the measured class's w64 is its fallback (no width reaches the target), the simulated
    # class's w16 meets it: the simulated class affords the wider MLP that runs at 30 fps
    run.negotiation[f"{dev.id}/default"]["meets_fps"] = False
    run.negotiation[f"{sim.id}/default"]["meets_fps"] = True
    assert headline(run, rows)[SWEEP]["device"] == f"{sim.id} (simulated)"
    # both meet it at the same width: the measured class
    run.negotiation[f"{dev.id}/default"].update(meets_fps=True, width=16)
    assert headline(run, rows)[SWEEP]["device"] == dev.id


def test_a_network_argument_is_a_name_or_bandwidth_and_round_trip() -> None:
    import argparse

    assert network_arg("220") == (220.0, 20.0)
    assert network_arg("10.05/10") == (10.05, 10.0)
    for bad in ("fast", "0/10", "10/-1", "nan/10", "10/10/10"):
        with pytest.raises(argparse.ArgumentTypeError, match=repr(bad)):
            network_arg(bad)


def test_the_network_trend_orders_bandwidths_not_round_trips() -> None:
    run = _run(("550", "10", SWEEP))
    rows = points(run)
    head = headline(run, rows)
    where = analysis(head, rows, run)

    def trend(reductions: dict[str, float], sweep_mbps: float) -> dict[str, Any]:
        run.networks[SWEEP] = (sweep_mbps, 10.0)
        for net, r in reductions.items():
            head[net]["latency_reduction"] = r
        return next(t for t in targets(run, rows, head, where) if "Fig. 19" in t["check"])

    # lego's case: the paper-equivalent network as fast as the 10 Mbit/s one, with a shorter
    # round trip and so the larger reduction: the two are not ordered
    ok = trend({"550": 0.15, "10": 0.47, SWEEP: 0.53}, 10.02)
    assert ok["ok"] is True, ok
    assert "550: 15.0 %" in ok["measured"]
    assert "not ordered" in ok["target"]
    # twice as fast, it must not give the larger reduction
    bad = trend({"550": 0.15, "10": 0.47, SWEEP: 0.53}, 20.0)
    assert bad["ok"] is False, bad
    assert bad["why"] == "10 below paper-equivalent"
    # the fastest network's reduction above a slower one's fails whatever the ties
    bad = trend({"550": 0.50, "10": 0.47, SWEEP: 0.53}, 10.02)
    assert bad["ok"] is False, bad
    assert bad["why"] == "10 below 550"
    # within a point is still non-decreasing
    assert trend({"550": 0.475, "10": 0.47, SWEEP: 0.53}, 10.02)["ok"] is True


def test_report_says_where_fps_is_measured() -> None:
    md = report_md(_doc(_run()))
    assert "measured on the `paper-equivalent` network's loads" in md
    assert "reused for the same variant on the other networks" in md
    # the other network's row of the measured class shows the sweep network's fps
    row = next(ln for ln in md.splitlines() if ln.startswith("| this-browser | default | 10 |"))
    assert row.endswith("| 13.0 [12.0–14.0] | 21.0 [20.0–22.0] |"), row
    # one network: every load of a measured variant has its window, nothing is reused
    one = _run(("550",))
    assert points(one)[0]["fps_network"] == "550"
    md = report_md(_doc(one))
    assert "measured on every load" in md
    assert "reused" not in md


@pytest.mark.browser
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_quick_mode_runs_end_to_end(viewer_store: Path, tmp_path: Path) -> None:
    out = tmp_path / "e2e"
    cmd = [sys.executable, "-m", "nerfhub", "bench", "e2e", "--quick"]
    cmd += ["--store", str(viewer_store), "--scene", "small", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=540, check=False)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    doc = json.loads((out / "e2e.json").read_text())
    assert doc["quick"] is True
    assert doc["reps"] == 1
    devices = {d["id"]: d for d in doc["devices"]}
    assert devices["this-browser"]["simulated"] is False
    assert any(d["simulated"] and d["source"] for d in devices.values())

    (scene,) = doc["scenes"]
    assert scene["name"] == "small"
    assert list(scene["networks"]) == ["550"]
    kinds = {ld["kind"] for ld in scene["loads"]}
    assert kinds == {"negotiated", "pinned"}
    for ld in scene["loads"]:
        assert ld["latency_ms"] > 0
        assert ld["bytes"] > 0
        # Chromium asks for gzip; the MLP's JSON comes back coded, the binary blobs not
        assert 0 < ld["wire_bytes"] < ld["bytes"], ld
        assert ld["network_ms"] is not None
        assert ld["network_ms"] > 0
        assert set(ld["parts"]) == {"manifest_ms", "download_ms", "decode_ms", "render_ms"}
        assert sum(ld["parts"].values()) == pytest.approx(ld["latency_ms"], abs=1.0)
        measured = ld["network"] == scene["sweep_network"] and (
            ld["kind"] == "pinned"
            or any(
                k.startswith("this-browser/") and n["variant"] == ld["variant"]
                for k, n in scene["negotiation"].items()
                if k != "this-browser/tol-2"  # the tolerance sweep reports no fps
            )
        )
        # the 5 s fps window runs where this browser's class needs it, on the sweep network;
        # a simulated class's fps is its LUT's
        assert (ld["fps"] is not None and ld["fps"] > 0) if measured else ld["fps"] is None
        assert ld["psnr_ref_db"] > 10
        assert 0 < ld["ssim_ref"] <= 1
        assert not ld["console_errors"], ld["console_errors"]
    contexts = {p["context"] for p in scene["points"]}
    assert contexts == {"default", "tol-2"}
    for p in scene["points"]:
        assert p["fps_network"] == (None if p["simulated"] else "550"), p
        for tag in ("nerfhub", "baseline"):
            assert p[tag]["latency_ms"]["median"] > 0, p
            assert p[tag]["bytes"]["median"] > 0, p
    # a simulated device takes its render time from its LUT
    sim = next(p for p in scene["points"] if p["simulated"])
    lut = sim["nerfhub"]["render_ms"]["median"]
    assert lut == pytest.approx(1000.0 / sim["nerfhub"]["fps"]["median"])

    head = doc["headline"]["small"]["550"]
    assert set(head) >= {
        "latency_reduction",
        "psnr_drop_db",
        "ssim_drop",
        "fps",
        "baseline_fps",
        "device",
        "size_reduction",
    }
    assert scene["headline_network"] == scene["sweep_network"] == "550"
    checks = {t["check"].split(" (")[0].split(",")[0] for t in scene["targets"]}
    assert any(c.startswith("latency reduction at 550") for c in checks), checks
    assert any(c.startswith("PSNR drop") for c in checks), checks
    assert any(c.startswith("Fig. 18") for c in checks), checks
    for t in scene["targets"]:
        assert t["ok"] in (True, False, None)
        assert t["measured"]
    parts = scene["analysis"]["parts"]
    assert parts["baseline"]["download_ms"] > 0
    assert 0 < scene["analysis"]["baseline_download_share"] < 1
    assert head["latency_reduction"] is not None
    assert head["fps"] > 0
    assert head["baseline_fps"] > 0
    figs = {p.split("-fig")[1].split("-")[0] for p in scene["plots"]}
    assert figs >= {"14", "15", "16", "17", "18", "19"}, scene["plots"]
    for plot in scene["plots"]:
        assert (out / plot).stat().st_size > 1000
    md = (out / "e2e.md").read_text()
    assert "Headline" in md
    assert "## Targets" in md
    assert "simulated" in md
    assert "nerfhub bench e2e --quick" in md


def test_a_store_without_the_scene_stops_before_any_load(tmp_path: Path) -> None:
    (tmp_path / "store" / "catalogs").mkdir(parents=True)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "nerfhub",
            "bench",
            "e2e",
            "--out",
            str(tmp_path / "out"),
            "--store",
            str(tmp_path / "store"),
            "--scene",
            "lego",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "no published scene 'lego'" in proc.stderr
    assert "nerfhub build" in proc.stderr
    assert not (tmp_path / "out").exists()  # nothing written


@pytest.mark.browser
def test_the_scene_crosses_the_throttled_network(browser: Any, server: str) -> None:
    """``throttle``'s rules really limit the scene's bytes (the viewer's code is exempt): at a
    rate that gives the baseline's bytes 3 s, its blobs take at least that long, far above
    the loopback (0.3-0.75 s on a loaded CI machine: a fixed 0.5 Mbit/s gave a 73 kB
    baseline 1.2 s, too thin a margin)."""
    from nerfhub.offline.evaluate.e2e import browser_load, get_json

    query = "scene=small&view=test:0&bench=off&variant=baseline"
    manifest = get_json(f"{server}/scenes/small?variant=baseline")
    size = sum(int(a["size"]) for a in manifest["assets"].values())
    mbps = size * 8 / 3.0 / 1e6
    slow = browser_load(browser, server, query, (mbps, 20.0), fps_window=False)
    fast = browser_load(browser, server, query, None, fps_window=False)
    assert slow["bytes"] == size
    transfer_ms = slow["bytes"] * 8 / (mbps * 1e6) * 1000
    assert slow["network_ms"] >= 0.9 * transfer_ms, (slow["network_ms"], transfer_ms)
    assert fast["network_ms"] < 0.5 * slow["network_ms"], (fast["network_ms"], slow["network_ms"])
    assert not slow["console_errors"]


@pytest.mark.browser
def test_a_load_reports_its_first_frame_or_the_viewers_error(browser: Any, server: str) -> None:
    """Without an fps window a load reports back from its first frame's own task (frame,
    manifest, timings), the same frame a load with the window captures at its end; a viewer
    error fails the load with the viewer's message, either way."""
    from nerfhub.errors import InputError
    from nerfhub.offline.evaluate.e2e import browser_load

    query = "scene=small&view=test:0&bench=off&variant=baseline"
    quick = browser_load(browser, server, query, None, fps_window=False)
    full = browser_load(browser, server, query, None, fps_window=True)
    assert quick["variant"] == full["variant"] == "baseline"
    assert quick["frame"].shape == full["frame"].shape
    assert (quick["frame"] == full["frame"]).all()  # the software GPU draws the same pixels
    assert quick["network_ms"] > 0
    assert quick["wire_bytes"] > 0
    assert quick["fps"] is None
    assert full["fps"] is not None
    for fps_window in (False, True):
        with pytest.raises(InputError, match="no scene 'nope'"):
            browser_load(
                browser, server, "scene=nope&view=test:0&bench=off", None, fps_window=fps_window
            )
