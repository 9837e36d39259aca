"""The report of ``nerfhub bench e2e``: issue 7's targets per scene and ``OUT/e2e.md``.

Both are pure functions of the typed results (``results``): the targets of the comparison
rows, the headline and the latency analysis; the Markdown of a whole ``E2EReport``, so a
stored ``e2e.json`` can be written out again (docs/results/e2e.md reads it).
"""

from __future__ import annotations

import itertools

from nerfhub.offline.evaluate.e2e.config import SAME_BANDWIDTH, SETTLE_MS
from nerfhub.offline.evaluate.e2e.loads import Summary, median
from nerfhub.offline.evaluate.e2e.results import (
    ComparisonRow,
    E2EReport,
    Headline,
    LatencyAnalysis,
    TargetCheck,
)
from nerfhub.offline.evaluate.e2e.scene import SceneRun
from nerfhub.offline.evaluate.e2e.stats import find_row

#: the paper's latency reductions at 0 dB / 30 fps (§5.1, Fig. 14): 56-66 % on synthetic
#: scenes, 26-55 % on realistic (forward-facing) ones; issue 7 asks for the low ends
REDUCTION_TARGETS = {"synthetic": 0.56, "forward": 0.26}
PSNR_DROP_MAX_DB = 1.0
SSIM_DROP_MAX = 0.02
#: a trend step counts as kept when the next median is within this fraction of the last
#: (two contexts that negotiate the same variant load the same bytes: only noise differs)
TREND_SLACK = 0.05


def _monotone(values: list[float | None], rising: bool) -> bool:
    vals = [v for v in values if v is not None]
    pairs = list(itertools.pairwise(vals))
    if rising:
        return all(b >= a * (1.0 - TREND_SLACK) for a, b in pairs)
    return all(b <= a * (1.0 + TREND_SLACK) for a, b in pairs)


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def targets(
    run: SceneRun, rows: list[ComparisonRow], head: dict[str, Headline], where: LatencyAnalysis
) -> list[TargetCheck]:
    """Issue 7's targets for one scene (and why a latency reduction was missed, from
    ``where``)."""
    h = head[run.headline_net]
    out: list[TargetCheck] = []

    def add(check: str, target: str, measured: str, ok: bool | None, why: str = "") -> None:
        out.append(TargetCheck(check, target, measured, ok, why))

    goal = REDUCTION_TARGETS.get(run.scene_type)
    red = h.latency_reduction
    why = ""
    if goal is not None and red is not None and red < goal:
        shared, mine = where.baseline.besides_download(), where.nerfhub.besides_download()
        why = (
            f"missed by {100 * (goal - red):.1f} points: the bytes are "
            f"{_pct(h.size_reduction)} smaller and the download was "
            f"{_pct(where.baseline_download_share)} of the baseline's latency, so the "
            f"smaller download alone allows {_pct(where.download_bound)}; the other parts "
            f"(manifest, decode, first frame: {shared:.0f} ms for the baseline, "
            f"{mine:.0f} ms for nerfhub) do not shrink with the bytes"
        )
    add(
        f"latency reduction at {run.headline_net} ({h.device})",
        f">= {_pct(goal)}" if goal is not None else "reported",
        _pct(red),
        None if goal is None or red is None else red >= goal,
        why,
    )
    bw = sorted((n for n in run.networks), key=lambda n: -run.networks[n].mbps)
    reds = [head[n].latency_reduction for n in bw]
    # paper Fig. 19 varies the bandwidth: each network is compared with every one at least
    # SAME_BANDWIDTH slower; two about as fast (e.g. a paper-equivalent link near 10 Mbit/s
    # at 10 ms and the 10 Mbit/s one at 80 ms) are not ordered: a longer round trip adds the
    # same time to both loads, which lowers the reduction, whatever the bandwidth
    slower = [
        (a, b)
        for a, b in itertools.combinations(bw, 2)
        if run.networks[a].mbps >= SAME_BANDWIDTH * run.networks[b].mbps
    ]
    broken = []
    for a, b in slower:
        ra, rb = head[a].latency_reduction, head[b].latency_reduction
        if ra is None or rb is None or rb < ra - 0.01:
            broken.append((a, b))
    add(
        "reduction grows as the network slows (Fig. 19)",
        "non-decreasing from the fastest network to the slowest (networks within "
        f"{SAME_BANDWIDTH - 1:.0%} of each other's bandwidth not ordered)",
        ", ".join(f"{n}: {_pct(r)}" for n, r in zip(bw, reds, strict=True)),
        None if not slower else not broken,
        "; ".join(f"{b} below {a}" for a, b in broken),
    )
    drop = h.psnr_drop_db
    add(
        f"PSNR drop vs the baseline ({h.psnr_basis})",
        f"<= {PSNR_DROP_MAX_DB:g} dB",
        "–" if drop is None else f"{drop:.2f} dB",
        None if drop is None else drop <= PSNR_DROP_MAX_DB,
    )
    sdrop = h.ssim_drop
    add(
        f"SSIM drop vs the baseline ({h.psnr_basis})",
        f"<= {SSIM_DROP_MAX:g}",
        "–" if sdrop is None else f"{sdrop:.4f}",
        None if sdrop is None else sdrop <= SSIM_DROP_MAX,
    )
    for dev in run.devices:
        row = find_row(rows, dev.id, "default", run.headline_net)
        f, fb = median(row.nerfhub.fps), median(row.baseline.fps)
        tag = dev.id + (" (simulated: LUT)" if dev.simulated else "")
        add(
            f"fps at 30 fps target, {tag}",
            ">= 30, or >= the baseline's where no width reaches 30",
            "–" if f is None else f"{f:.1f} (baseline {fb:.1f})" if fb is not None else f"{f:.1f}",
            None if f is None else (f >= 30.0 or (fb is not None and f >= fb * 0.95)),
        )
    for group, rising, fig in (("fps", True, "17"), ("tol", False, "18")):
        for dev in run.devices:

            def key(r: ComparisonRow, rising: bool = rising) -> float:
                return r.fps_target if rising else r.qtol

            rs = sorted(
                (
                    r
                    for r in rows
                    if r.device == dev.id and group in r.groups and r.network == run.sweep_net
                ),
                key=key,
            )
            if len(rs) < 2:
                continue
            lat = [median(r.nerfhub.latency_ms) for r in rs]
            trend = "rises with the fps target" if rising else "falls with the tolerance"
            shape = "non-decreasing" if rising else "non-increasing"
            seq = []
            for r, v in zip(rs, lat, strict=True):
                ms = "–" if v is None else f"{v:.0f} ms"
                seq.append(f"{key(r):g}: {ms} ({r.variant.split('-')[0]})")
            add(
                f"Fig. {fig}: latency {trend}, {dev.id}",
                f"{shape} (±{100 * TREND_SLACK:.0f} % noise)",
                ", ".join(seq),
                _monotone(lat, rising),
            )
    return out


def _fmt(s: Summary | None, digits: int = 0) -> str:
    if s is None:
        return "–"
    m, lo, hi = s.median, s.min, s.max
    if s.n == 1 or abs(hi - lo) < 10 ** (-digits):
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} [{lo:.{digits}f}–{hi:.{digits}f}]"


def _num(x: float | None, fmt: str) -> str:
    return "–" if x is None else format(x, fmt)


def _method(report: E2EReport) -> list[str]:
    """How the loads were made and measured."""
    # the fps window runs on the sweep network's loads only (one network: every load)
    sweeps = " / ".join(sorted({f"`{s.sweep_network}`" for s in report.scenes}))
    several = len(report.networks) > 1
    fps_where = f"the {sweeps} network's loads" if several else "every load"
    fps_reuse = (
        ", and reused for the same variant on the other networks: the window starts after "
        "the last byte, so the network does not enter it"
        if several
        else ""
    )
    lines = [
        "",
        "## Method",
        "",
        "Every load is a fresh Chromium context (empty cache) throttled through the DevTools "
        "protocol (`Network.emulateNetworkConditionsByRule`), opening the viewer at the "
        "dataset view `test:0` (benchmark off). The viewer sends its first request "
        f"{SETTLE_MS} ms after the navigation began (`settle={SETTLE_MS}`), once its own "
        "start-up is over (its code compiled, the new tab's initial document torn down), so "
        "that the latency runs from a user's request of a scene in a viewer that is up "
        "(paper §1). Latency = the "
        "viewer's request-to-first-rendered-frame (`nerfhub:first-frame`); network = "
        "Resource Timing "
        "(last blob's `responseEnd` minus the manifest's `startTime`). Quality = PSNR/SSIM of"
        " the captured frame against the highest-quality variant's frame in the same browser "
        "(`ref`) and against the dataset image where the dataset is present (`gt`). fps = "
        f"mean of `nerfhub:fps` over 5 s after the first frame, measured on {fps_where} of a "
        "variant this browser's class negotiated in the default context or the fps sweep and "
        "of the baseline (a simulated class's fps is its LUT's, and the tolerance sweep "
        "reports no fps, so loads only simulated classes or the tolerance sweep chose skip "
        f"the 5 s){fps_reuse}. Each "
        "distinct variant is loaded once per (network, repetition) and shared by the contexts"
        " that negotiate it; the fps and tolerance sweeps run on the headline network; the "
        "baseline is pinned (`variant=baseline`) and loaded last on even repetitions, first "
        "on odd ones. Medians with [min–max] over the "
        "repetitions. A simulated device's render time and fps come from its LUT, whose rates"
        " are at the canvas its file names (the paper's 800×800 / 1008×756), while this "
        "browser renders the dataset view at the store's resolution. The viewer's own code "
        "(`/client/…`: its modules, three.js, the Draco decoder) is exempt from the throttle,"
        " as a returning visitor's cache would have it: only the scene (`/scenes`, `/assets`)"
        " crosses the throttled network, and no context has any of it cached.",
        "",
        "Networks (Mbit/s, RTT): "
        + ", ".join(f"{n} ({c[0]:.3g}, {c[1]:g} ms)" for n, c in report.networks.items())
        + ". `paper-equivalent`: the bandwidth at which the baseline's bytes take 1.1 s.",
        "",
        "Device classes:",
        "",
    ]
    for d in report.devices:
        tag = (
            "*simulated*: first-frame render time and fps from its LUT"
            if d.simulated
            else "measured"
        )
        lines.append(f"- `{d.id}` ({tag}) — {d.source}")
    return lines


def _headline(report: E2EReport) -> list[str]:
    lines = ["", "## Headline (0 dB, 30 fps)", ""]
    lines += [
        "The paper's default context on the device class that affords the widest MLP (the "
        "widest critical width that meets the fps target; a class where no width meets it "
        "affords none). PSNR/SSIM drops are the baseline's minus nerfhub's, against ground "
        "truth where the dataset view is there (else against the reference frame).",
        "",
        "| scene | network | device | variant | latency ms (baseline) | latency reduction "
        "| bytes (baseline) | on the wire (baseline) | PSNR drop (dB) | SSIM drop | basis "
        "| fps | baseline fps |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for scene, nets in report.headline.items():
        for net, h in nets.items():
            lines.append(
                f"| {scene} | {net} ({h.network.mbps:.3g} Mbit/s) | {h.device} "
                f"| {h.variant} | {_num(h.latency_ms, '.0f')} "
                f"({_num(h.baseline_latency_ms, '.0f')}) | {_pct(h.latency_reduction)} "
                f"| {_num(h.bytes, ',.0f')} ({_num(h.baseline_bytes, ',.0f')}) "
                f"| {_num(h.wire_bytes, ',.0f')} "
                f"({_num(h.baseline_wire_bytes, ',.0f')}) "
                f"| {_num(h.psnr_drop_db, '.2f')} | {_num(h.ssim_drop, '.4f')} "
                f"| {h.psnr_basis} | {_num(h.fps, '.1f')} | {_num(h.baseline_fps, '.1f')} |"
            )
    return lines


def _targets(report: E2EReport) -> list[str]:
    lines = ["", "## Targets", ""]
    lines += [
        "Measured side by side in this run. ✓ met, ✗ missed, – no target or not measurable.",
        "",
        "| scene | check | target | measured | |",
        "|---|---|---|---|---|",
    ]
    for scene in report.scenes:
        for t in scene.targets:
            mark = "–" if t.ok is None else ("✓" if t.ok else "✗")
            lines.append(f"| {scene.name} | {t.check} | {t.target} | {t.measured} | {mark} |")
    misses = [(scene.name, t) for scene in report.scenes for t in scene.targets if t.why]
    if misses:
        lines.append("")
        lines += [f"- **{name}**, {t.check}: {t.why}." for name, t in misses]
    lines += ["", "### Where the headline's latency goes", ""]
    lines += [
        "Medians of the parts (ms) of the headline loads: manifest (request to manifest), "
        "download (manifest to last blob), decode (PNG + Draco + MLP), first frame (a "
        "simulated device's from its LUT). *download bound*: the reduction the smaller "
        "bytes would give if download were the only part that changed.",
        "",
        "| scene | load | manifest | download | decode | first frame | baseline download "
        "share | size reduction | download bound |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for scene in report.scenes:
        a = scene.analysis
        for tag in ("nerfhub", "baseline"):
            p = a.side(tag)
            extra = (
                f"{_pct(a.baseline_download_share)} | {_pct(a.size_reduction)} | "
                f"{_pct(a.download_bound)}"
                if tag == "nerfhub"
                else " | | "
            )
            lines.append(
                f"| {scene.name} | {tag} | {_num(p.manifest_ms, '.0f')} "
                f"| {_num(p.download_ms, '.0f')} | {_num(p.decode_ms, '.0f')} "
                f"| {_num(p.render_ms, '.1f')} | {extra} |"
            )
    return lines


def _training(report: E2EReport) -> list[str]:
    tr = [s for s in report.scenes if s.training]
    if not tr:
        return []
    lines = ["", "## Training figures (Figs. 23, 24)", ""]
    lines += [
        "From each store's own training (`work/NAME/train`): test-view PSNR vs ground "
        "truth per width of the progressive model next to the width-16 baseline "
        "(Fig. 23), and the d-bit atlas with and without selected MLP fine-tuning "
        "(Fig. 24, reference renderer).",
        "",
    ]
    for s in tr:
        assert s.training is not None
        f23, f24 = s.training["fig23"], s.training.get("fig24")
        ws = sorted(f23["model"], key=int)
        cells = " | ".join(f"w{w} {f23['model'][w]:.2f}" for w in ws)
        lines.append(
            f"- {s.name} (Fig. 23, {f23['views']} views): {cells} | baseline "
            f"{_num(f23['baseline'], '.2f')} dB"
        )
        if f24:
            gains = ", ".join(
                f"w{k.split(':')[0]} {k.split(':')[1]} bit {v['plain_db']:.2f}→"
                f"{v['tuned_db']:.2f} dB ({v['gain_db']:+.2f})"
                for k, v in sorted(f24["cells"].items())
            )
            lines.append(f"- {s.name} (Fig. 24, {f24['views']} views): {gains}")
    return lines


def _scenes(report: E2EReport) -> list[str]:
    lines: list[str] = []
    for scene in report.scenes:
        lines += ["", f"## {scene.name}", ""]
        lines.append(
            f"Store `{scene.store}`, reference frame: `{scene.reference.variant}`; "
            f"ground truth: {scene.ground_truth or 'not available (skipped)'}; baseline "
            f"{scene.baseline_bytes} B."
        )
        lines += [
            "",
            "| device | context | network | variant | bytes | latency ms | baseline ms "
            "| reduction | network ms | decode ms | render ms | PSNR ref | base PSNR ref "
            "| PSNR gt | base PSNR gt | SSIM ref | fps | base fps |",
            "|" + "---|" * 18,
        ]
        for r in scene.points:
            n, b = r.nerfhub, r.baseline
            red = "–" if r.latency_reduction is None else f"{100 * r.latency_reduction:.1f} %"
            dev = r.device + (" (sim.)" if r.simulated else "")
            lines.append(
                f"| {dev} | {r.context} | {r.network} | {r.variant} | "
                f"{_fmt(n.bytes)} | {_fmt(n.latency_ms)} | {_fmt(b.latency_ms)} | {red} | "
                f"{_fmt(n.network_ms)} | {_fmt(n.decode_ms)} | {_fmt(n.render_ms, 1)} | "
                f"{_fmt(n.psnr_ref_db, 2)} | {_fmt(b.psnr_ref_db, 2)} | "
                f"{_fmt(n.psnr_gt_db, 2)} | {_fmt(b.psnr_gt_db, 2)} | "
                f"{_fmt(n.ssim_ref, 3)} | {_fmt(n.fps, 1)} | {_fmt(b.fps, 1)} |"
            )
        lines.append("")
        lines += [f"![{p}]({p})" for p in scene.plots]
    return lines


def report_md(report: E2EReport) -> str:
    """``OUT/e2e.md``: machine, method, headline, targets, training figures, every row."""
    lines = [
        "# End-to-end: nerfhub vs the MobileNeRF baseline in a browser (issue 7)",
        "",
        f"Generated {report.generated} by `{report.command}`.",
        "",
        "## Machine and versions",
        "",
    ]
    lines += [f"- {k}: {v}" for k, v in report.machine.items()]
    lines += _method(report)
    lines += _headline(report)
    lines += _targets(report)
    lines += _training(report)
    lines += _scenes(report)
    lines.append("")
    return "\n".join(lines)
