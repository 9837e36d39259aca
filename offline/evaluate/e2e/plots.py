"""Plots of ``nerfhub bench e2e`` in the style of the paper's Figs. 14-19, 23 and 24.

Pure functions of the report's comparison rows (``stats.points``), its device classes and
the training figures (``training_figures.figures``); each writes one PNG into ``out`` and
returns its file name.

- Fig. 14: latency per device class, nerfhub vs the baseline, stacked by part (manifest,
  download, decode, first frame) at the paper's default context on the headline network;
- Fig. 15: fps per device class vs the 30 fps target;
- Fig. 16: bytes and quality (PSNR, SSIM) per device class;
- Fig. 17: the fps-target sweep: latency, fps, PSNR, bytes;
- Fig. 18: the tolerance sweep: latency, PSNR, bytes;
- Fig. 19: latency per network, nerfhub vs the baseline, with the reduction;
- Fig. 23: PSNR per MLP width of the progressively trained model vs the baseline (width 16);
- Fig. 24: PSNR with and without selected MLP fine-tuning per bit depth.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nerfhub.offline.evaluate.e2e.devices import DeviceClass
from nerfhub.offline.evaluate.e2e.loads import Summary
from nerfhub.offline.evaluate.e2e.results import ComparisonRow

PARTS = (
    ("manifest_ms", "manifest"),
    ("download_ms", "download"),
    ("decode_ms", "decode"),
    ("render_ms", "first frame"),
)
TAGS = (("nerfhub", "nerfhub"), ("baseline", "baseline (MobileNeRF default)"))


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _med(s: Summary | None) -> float:
    return float("nan") if s is None else float(s.median)


def _err(stats: Sequence[Summary | None]) -> list[list[float]]:
    """Error bars (min, max) around the medians; zero where a point has no figure."""
    lo, hi = [], []
    for s in stats:
        if s is None:
            lo.append(0.0)
            hi.append(0.0)
        else:
            lo.append(max(0.0, s.median - s.min))
            hi.append(max(0.0, s.max - s.median))
    return [lo, hi]


def _label(dev: DeviceClass) -> str:
    return dev.id + ("\n(simulated)" if dev.simulated else "")


def _save(fig: Any, out: Path, name: str) -> str:
    path = out / name
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    _plt().close(fig)
    return path.name


def _row(rows: list[ComparisonRow], device: str, network: str) -> ComparisonRow | None:
    """The default context's row of ``device`` on ``network``, if there is one."""
    return next(
        (r for r in rows if r.device == device and r.context == "default" and r.network == network),
        None,
    )


def _x(row: ComparisonRow, group: str) -> float:
    """A sweep row's x: its fps target (Fig. 17) or its tolerance (Fig. 18)."""
    return row.fps_target if group == "fps" else row.qtol


def _paired_bars(
    ax: Any,
    rows: list[ComparisonRow],
    devices: list[DeviceClass],
    net: str,
    key: str,
    scale: float = 1.0,
) -> None:
    """nerfhub's and the baseline's ``key`` per device class at the default context on
    ``net``: two bars per class, medians with min-max error bars."""
    width = 0.38
    for j, (tag, name) in enumerate(TAGS):
        stats = []
        for dev in devices:
            row = _row(rows, dev.id, net)
            stats.append(None if row is None else row.side(tag).figure(key))
        xs = np.arange(len(devices)) + (j - 0.5) * width
        err = [[e * scale for e in side] for side in _err(stats)]
        ax.bar(xs, [_med(s) * scale for s in stats], width, yerr=err, capsize=3, label=name)


def latency_parts(
    scene: str, rows: list[ComparisonRow], devices: list[DeviceClass], net: str, out: Path
) -> str:
    """Fig. 14: stacked latency parts per device class, nerfhub next to the baseline."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    width = 0.38
    for i, dev in enumerate(devices):
        row = _row(rows, dev.id, net)
        if row is None:
            continue
        for j, (tag, _) in enumerate(TAGS):
            x = i + (j - 0.5) * width
            bottom = 0.0
            for k, (part, name) in enumerate(PARTS):
                h = _med(row.side(tag).figure(part))
                h = 0.0 if np.isnan(h) else h
                ax.bar(
                    x,
                    h,
                    width,
                    bottom=bottom,
                    color=f"C{k}",
                    alpha=1.0 if tag == "nerfhub" else 0.45,
                    edgecolor="black",
                    linewidth=0.4,
                    label=name if (i == 0 and j == 0) else None,
                )
                bottom += h
            total = row.side(tag).latency_ms
            ax.errorbar(x, _med(total), yerr=_err([total]), fmt="none", color="black", capsize=3)
            ax.text(x, bottom, "N" if tag == "nerfhub" else "B", ha="center", va="bottom", size=7)
        red = row.latency_reduction
        if red is not None:
            ax.text(i, 0, f"−{100 * red:.0f} %", ha="center", va="top", size=7, color="C3")
    ax.set_xticks(range(len(devices)), [_label(d) for d in devices], fontsize=7)
    ax.set_ylabel("latency to first frame (ms)")
    ax.set_title(f"{scene}: latency by part, N = nerfhub, B = baseline ({net} network)", size=9)
    ax.legend(fontsize=7)
    return _save(fig, out, f"e2e-{scene}-fig14-latency.png")


def smoothness(
    scene: str, rows: list[ComparisonRow], devices: list[DeviceClass], net: str, out: Path
) -> str:
    """Fig. 15: fps per device class, nerfhub vs the baseline, with the 30 fps target."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.6, 3.4))
    _paired_bars(ax, rows, devices, net, "fps")
    ax.axhline(30, color="C3", ls="--", lw=1, label="target 30 fps")
    ax.set_xticks(range(len(devices)), [_label(d) for d in devices], fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("fps (5 s after the first frame)")
    ax.set_title(f"{scene}: smoothness (0 dB, 30 fps)", size=9)
    ax.legend(fontsize=7)
    return _save(fig, out, f"e2e-{scene}-fig15-fps.png")


def size_quality(
    scene: str, rows: list[ComparisonRow], devices: list[DeviceClass], net: str, out: Path
) -> str:
    """Fig. 16: bytes, PSNR and SSIM per device class, nerfhub vs the baseline."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(9.6, 3.2))
    gt = any(r.baseline.psnr_gt_db is not None for r in rows if r.context == "default")
    panels = [
        ("bytes", "size (MB)", 1e-6),
        ("psnr_gt_db" if gt else "psnr_ref_db", "PSNR (dB)" + (" vs GT" if gt else " vs ref"), 1),
        ("ssim_gt" if gt else "ssim_ref", "SSIM" + (" vs GT" if gt else " vs ref"), 1),
    ]
    for ax, (key, ylabel, scale) in zip(axes, panels, strict=True):
        _paired_bars(ax, rows, devices, net, key, scale)
        ax.set_xticks(range(len(devices)), [_label(d) for d in devices], fontsize=6)
        ax.set_ylabel(ylabel, fontsize=8)
        if key != "bytes":
            vals = [
                _med(r.side(t).figure(key))
                for r in rows
                if r.context == "default" and r.network == net
                for t in ("nerfhub", "baseline")
            ]
            vals = [v for v in vals if not np.isnan(v)]
            if vals:
                pad = 0.15 * (max(vals) - min(vals)) + (0.5 if key.startswith("psnr") else 0.01)
                ax.set_ylim(min(vals) - pad, max(vals) + pad)
    axes[0].legend(fontsize=6)
    fig.suptitle(f"{scene}: size and quality (0 dB, 30 fps)", size=9)
    return _save(fig, out, f"e2e-{scene}-fig16-size-quality.png")


def sweep(
    scene: str,
    rows: list[ComparisonRow],
    devices: list[DeviceClass],
    net: str,
    out: Path,
    *,
    group: str,
) -> str:
    """Fig. 17 (``group="fps"``: latency, fps, PSNR, bytes vs the fps target) or Fig. 18
    (``group="tol"``: latency, PSNR, bytes vs the quality tolerance)."""
    plt = _plt()
    xlabel = "fps target" if group == "fps" else "tolerance (dB)"
    panels: list[tuple[str, str, float]] = [("latency_ms", "latency (ms)", 1.0)]
    if group == "fps":
        panels.append(("fps", "fps", 1.0))
    panels += [("psnr_ref_db", "PSNR vs ref (dB)", 1.0), ("bytes", "size (MB)", 1e-6)]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.0 * len(panels), 3.1))
    for ax, (key, ylabel, scale) in zip(axes, panels, strict=True):
        for i, dev in enumerate(devices):
            rs = sorted(
                (r for r in rows if r.device == dev.id and group in r.groups and r.network == net),
                key=lambda r: _x(r, group),
            )
            if not rs:
                continue
            xs = [_x(r, group) for r in rs]
            stats = [r.nerfhub.figure(key) for r in rs]
            err = [[e * scale for e in side] for side in _err(stats)]
            ax.errorbar(
                xs,
                [_med(s) * scale for s in stats],
                yerr=err,
                fmt="-o",
                color=f"C{i}",
                capsize=3,
                label=dev.id + (" (sim.)" if dev.simulated else ""),
            )
            base = rs[0].baseline.figure(key)
            ax.axhline(_med(base) * scale, color=f"C{i}", ls=":", lw=0.8)
        if key == "fps":
            ax.set_yscale("log")
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.set_xticks(sorted({_x(r, group) for r in rows if group in r.groups}))
    axes[0].legend(fontsize=6)
    fig_no = "17" if group == "fps" else "18"
    fig.suptitle(f"{scene}: {xlabel} sweep ({net} network; dotted: baseline per device)", size=9)
    return _save(fig, out, f"e2e-{scene}-fig{fig_no}-{group}.png")


def networks(
    scene: str,
    rows: list[ComparisonRow],
    devices: list[DeviceClass],
    nets: list[str],
    out: Path,
) -> str:
    """Fig. 19: latency per network (nerfhub solid, baseline hatched) and the reduction."""
    plt = _plt()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9.6, 3.4))
    width = 0.8 / max(1, 2 * len(devices))
    for i, dev in enumerate(devices):
        found = [_row(rows, dev.id, n) for n in nets]
        for j, (tag, name) in enumerate(TAGS):
            stats = [None if r is None else r.side(tag).latency_ms for r in found]
            xs = np.arange(len(nets)) + (2 * i + j - len(devices) + 0.5) * width
            ax.bar(
                xs,
                [_med(s) for s in stats],
                width,
                yerr=_err(stats),
                capsize=2,
                color=f"C{i}",
                hatch=None if tag == "nerfhub" else "///",
                alpha=1.0 if tag == "nerfhub" else 0.5,
                label=f"{dev.id} {name}",
            )
        ax2.plot(
            nets,
            [
                np.nan if r is None or r.latency_reduction is None else 100 * r.latency_reduction
                for r in found
            ],
            "-o",
            color=f"C{i}",
            label=dev.id + (" (simulated)" if dev.simulated else ""),
        )
    ax.set_xticks(range(len(nets)), nets, fontsize=7)
    ax.set_yscale("log")
    ax.set_xlabel("network (Mbit/s)", fontsize=8)
    ax.set_ylabel("latency to first frame (ms)", fontsize=8)
    ax.legend(fontsize=5)
    ax2.set_xlabel("network (Mbit/s)", fontsize=8)
    ax2.set_ylabel("latency reduction vs baseline (%)", fontsize=8)
    ax2.axhline(0, color="grey", lw=0.5)
    ax2.legend(fontsize=6)
    fig.suptitle(f"{scene}: networks (0 dB, 30 fps)", size=9)
    return _save(fig, out, f"e2e-{scene}-fig19-networks.png")


def widths_vs_baseline(scene: str, fig23: dict[str, Any], out: Path) -> str:
    """Fig. 23: test-view PSNR per width of the progressive model vs the baseline (w16)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.6, 3.2))
    ws = sorted(int(w) for w in fig23["model"])
    ax.bar([str(w) for w in ws], [fig23["model"][str(w)] for w in ws], color="C0", label="nerfhub")
    if fig23.get("baseline") is not None:
        ax.bar(["16 (baseline)"], [fig23["baseline"]], color="C1", label="baseline")
    vals = [*fig23["model"].values(), *([fig23["baseline"]] if fig23.get("baseline") else [])]
    ax.set_ylim(min(vals) - 1.0, max(vals) + 0.5)
    ax.set_xlabel("MLP hidden channels", fontsize=8)
    ax.set_ylabel("PSNR vs ground truth (dB)", fontsize=8)
    ax.set_title(f"{scene}: constrained progressive training ({fig23['views']} test views)", size=8)
    ax.legend(fontsize=7)
    return _save(fig, out, f"e2e-{scene}-fig23-widths.png")


def smf_gains(scene: str, fig24: dict[str, Any], out: Path) -> str:
    """Fig. 24: PSNR with / without selected MLP fine-tuning per bit depth, per width."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 3.2))
    cells = fig24["cells"]
    widths = sorted({int(k.split(":")[0]) for k in cells})
    bits = sorted({int(k.split(":")[1]) for k in cells})
    width = 0.8 / (2 * len(widths))
    for i, w in enumerate(widths):
        for j, key in enumerate(("plain_db", "tuned_db")):
            xs = np.arange(len(bits)) + (2 * i + j - len(widths) + 0.5) * width
            ax.bar(
                xs,
                [cells[f"{w}:{d}"][key] for d in bits],
                width,
                color=f"C{i}",
                alpha=1.0 if key == "tuned_db" else 0.45,
                label=f"w{w} " + ("with SMF" if key == "tuned_db" else "without"),
            )
    ax.set_xticks(range(len(bits)), [f"{d} bit" for d in bits])
    ax.set_ylabel("PSNR vs ground truth (dB)", fontsize=8)
    lo = min(c["plain_db"] for c in cells.values())
    hi = max(c["tuned_db"] for c in cells.values())
    ax.set_ylim(lo - 1.0, hi + 0.5)
    ax.set_title(f"{scene}: selected MLP fine-tuning ({fig24['views']} test views)", size=8)
    ax.legend(fontsize=6)
    return _save(fig, out, f"e2e-{scene}-fig24-smf.png")


def scene_plots(
    scene: str,
    rows: list[ComparisonRow],
    devices: list[DeviceClass],
    nets: list[str],
    headline_net: str,
    sweep_net: str,
    out: Path,
    training: dict[str, Any] | None,
) -> list[str]:
    """Every plot of one scene (the training figures when the store has them)."""
    makers: list[Callable[[], str]] = [
        lambda: latency_parts(scene, rows, devices, headline_net, out),
        lambda: smoothness(scene, rows, devices, headline_net, out),
        lambda: size_quality(scene, rows, devices, headline_net, out),
        lambda: sweep(scene, rows, devices, sweep_net, out, group="fps"),
        lambda: sweep(scene, rows, devices, sweep_net, out, group="tol"),
        lambda: networks(scene, rows, devices, nets, out),
    ]
    if training and training.get("fig23"):
        makers.append(lambda: widths_vs_baseline(scene, training["fig23"], out))
    if training and training.get("fig24"):
        makers.append(lambda: smf_gains(scene, training["fig24"], out))
    return [make() for make in makers]
