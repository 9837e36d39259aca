"""The statistics and targets of ``nerfhub bench e2e`` without a browser: how ``points``
reports the fps of the networks whose loads skip the 5 s window, which loads need that
window, which class gives the headline, the Fig. 19 trend, and what the report says."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from nerfhub.offline.evaluate.e2e.config import FPS_GROUPS, contexts, network_arg
from nerfhub.offline.evaluate.e2e.loads import Summary, median
from nerfhub.offline.evaluate.e2e.report import targets
from nerfhub.offline.evaluate.e2e.results import TargetCheck
from nerfhub.offline.evaluate.e2e.stats import analysis, headline, points
from tests.offline.evaluate.e2e.helpers import SWEEP, markdown, negotiated, scene_run


def test_points_reuse_the_sweep_networks_fps() -> None:
    run = scene_run()
    assert run.sweep_net == SWEEP
    dev, sim = run.devices
    rows = points(run)
    row = {(r.device, r.context, r.network): r for r in rows}
    here, there = row[(dev.id, "default", SWEEP)], row[(dev.id, "default", "10")]
    assert here.fps_network == there.fps_network == SWEEP
    assert here.nerfhub.fps == Summary(13.0, 12.0, 14.0, 2)
    assert here.baseline.fps == Summary(21.0, 20.0, 22.0, 2)
    assert there.nerfhub.fps == here.nerfhub.fps
    assert there.baseline.fps == here.baseline.fps
    # everything but fps stays the row's own network's
    assert there.nerfhub.latency_ms == Summary(900.0, 900.0, 900.0, 1)
    assert median(here.nerfhub.latency_ms) == 300.0
    # only the default context is on the other network
    assert (dev.id, "tol-2", SWEEP) in row
    assert (dev.id, "tol-2", "10") not in row
    # a simulated class's fps is its LUT's on every network
    for net in (SWEEP, "10"):
        s = row[(sim.id, "default", net)]
        assert s.fps_network is None
        assert median(s.nerfhub.fps) == 40.0
        assert median(s.baseline.fps) == 40.0
        assert median(s.nerfhub.render_ms) == pytest.approx(25.0)
    head = headline(run, rows)  # the measured class affords the widest MLP here
    assert head["10"].fps == head[SWEEP].fps == 13.0
    assert head["10"].baseline_fps == head[SWEEP].baseline_fps == 21.0
    assert head["10"].fps_network == SWEEP
    fps_checks = [
        t for t in targets(run, rows, head, analysis(head, rows, run)) if "fps at" in t.check
    ]
    assert [t.measured for t in fps_checks] == ["13.0 (baseline 21.0)", "40.0 (baseline 40.0)"]


def test_the_fps_window_runs_for_the_contexts_that_report_fps() -> None:
    run = scene_run()
    dev = run.devices[0]
    # the measured class: w64 by default, w48 at 2 dB; the simulated class w16 everywhere
    run.negotiation[f"{dev.id}/tol-2"] = negotiated("w48", 48)
    assert run.measured_fps_needed("baseline")
    assert run.measured_fps_needed("w64")  # the default context (Fig. 15, the headline)
    assert not run.measured_fps_needed("w48")  # the tolerance sweep only (Fig. 18: no fps)
    assert not run.measured_fps_needed("w16")  # a simulated class's fps is its LUT's
    # a variant the tolerance sweep shares with a context that reports fps keeps its window
    run.negotiation[f"{dev.id}/tol-2"] = negotiated("w64", 64)
    assert run.measured_fps_needed("w64")
    full = {c.name: c.groups for c in contexts(quick=False)}
    no_fps = {n for n, groups in full.items() if not set(groups) & set(FPS_GROUPS)}
    assert no_fps == {"tol-0.5", "tol-1", "tol-2"}


def test_the_headline_class_is_the_widest_that_meets_the_fps_target() -> None:
    run = scene_run()
    dev, sim = run.devices
    rows = points(run)
    # neither says whether its width meets the target: the wider critical width
    assert headline(run, rows)[SWEEP].device == dev.id
    # the measured class's w64 is its fallback (no width reaches the target), the simulated
    # class's w16 meets it: the simulated class affords the wider MLP that runs at 30 fps
    mine, theirs = f"{dev.id}/default", f"{sim.id}/default"
    run.negotiation[mine] = dataclasses.replace(run.negotiation[mine], meets_fps=False)
    run.negotiation[theirs] = dataclasses.replace(run.negotiation[theirs], meets_fps=True)
    assert headline(run, rows)[SWEEP].device == f"{sim.id} (simulated)"
    # both meet it at the same width: the measured class
    run.negotiation[mine] = dataclasses.replace(run.negotiation[mine], meets_fps=True, width=16)
    assert headline(run, rows)[SWEEP].device == dev.id


def test_a_network_argument_is_a_name_or_bandwidth_and_round_trip() -> None:
    assert network_arg("220") == (220.0, 20.0)
    assert network_arg("10.05/10") == (10.05, 10.0)
    for bad in ("fast", "0/10", "10/-1", "nan/10", "10/10/10"):
        with pytest.raises(argparse.ArgumentTypeError, match=repr(bad)):
            network_arg(bad)


def test_the_network_trend_orders_bandwidths_not_round_trips() -> None:
    run = scene_run(("550", "10", SWEEP))
    rows = points(run)
    head = headline(run, rows)
    where = analysis(head, rows, run)

    def trend(reductions: dict[str, float], sweep_mbps: float) -> TargetCheck:
        run.networks[SWEEP] = run.networks[SWEEP]._replace(mbps=sweep_mbps)
        for net, r in reductions.items():
            head[net] = dataclasses.replace(head[net], latency_reduction=r)
        return next(t for t in targets(run, rows, head, where) if "Fig. 19" in t.check)

    # a paper-equivalent network as fast as the 10 Mbit/s one, with a shorter round trip
    # and so the larger reduction: the two are not ordered
    ok = trend({"550": 0.15, "10": 0.47, SWEEP: 0.53}, 10.02)
    assert ok.ok is True, ok
    assert "550: 15.0 %" in ok.measured
    assert "not ordered" in ok.target
    # twice as fast, it must not give the larger reduction
    bad = trend({"550": 0.15, "10": 0.47, SWEEP: 0.53}, 20.0)
    assert bad.ok is False, bad
    assert bad.why == "10 below paper-equivalent"
    # the fastest network's reduction above a slower one's fails whatever the ties
    bad = trend({"550": 0.50, "10": 0.47, SWEEP: 0.53}, 10.02)
    assert bad.ok is False, bad
    assert bad.why == "10 below 550"
    # within a point is still non-decreasing
    assert trend({"550": 0.475, "10": 0.47, SWEEP: 0.53}, 10.02).ok is True


def test_report_says_where_fps_is_measured() -> None:
    md = markdown(scene_run())
    assert "measured on the `paper-equivalent` network's loads" in md
    assert "reused for the same variant on the other networks" in md
    # the other network's row of the measured class shows the sweep network's fps
    row = next(ln for ln in md.splitlines() if ln.startswith("| this-browser | default | 10 |"))
    assert row.endswith("| 13.0 [12.0–14.0] | 21.0 [20.0–22.0] |"), row
    # one network: every load of a measured variant has its window, nothing is reused
    one = scene_run(("550",))
    assert points(one)[0].fps_network == "550"
    md = markdown(one)
    assert "measured on every load" in md
    assert "reused" not in md
