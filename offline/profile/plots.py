"""Profiling plots (matplotlib, PNG): the fronts like paper Fig. 11 / 22 and the indicators
over generations like Fig. 12."""

from __future__ import annotations

from pathlib import Path

from nerfhub.atomic import atomic_write_bytes
from nerfhub.offline.profile.results import SceneProfile


def _save(fig: object, path: Path) -> None:
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")  # type: ignore[attr-defined]
    plt.close(fig)  # type: ignore[arg-type]
    atomic_write_bytes(path, buf.getvalue())


def plot_fronts(profile: SceneProfile, path: Path | str, title: str = "") -> Path:
    """One panel per width: every evaluated configuration, the stored Pareto variants, the
    exact front when computed, and the baseline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    widths = sorted(profile.widths)
    fig, axes = plt.subplots(
        1, len(widths), figsize=(4.2 * len(widths), 3.6), squeeze=False, sharey=True
    )
    b = profile.baseline
    for ax, w in zip(axes[0], widths, strict=True):
        wp = profile.widths[w]
        ax.scatter(
            [p.size_bytes / 1e6 for p in wp.evaluated],
            [p.score.psnr_db for p in wp.evaluated],
            s=8,
            c="0.7",
            label="evaluated",
        )
        if wp.exact is not None:
            ef = sorted(wp.exact["front"], key=lambda p: p["size_bytes"])
            ax.step(
                [p["size_bytes"] / 1e6 for p in ef],
                [p["psnr_db"] for p in ef],
                where="post",
                c="tab:blue",
                lw=1,
                label="exact front",
            )
        v = wp.variants
        ax.scatter(
            [p.size_bytes / 1e6 for p in v],
            [p.score.psnr_db for p in v],
            marker="*",
            s=40,
            c="tab:orange",
            label=f"stored ({len(v)})",
            zorder=3,
        )
        ax.scatter(
            [b.size_bytes / 1e6],
            [b.score.psnr_db],
            marker="^",
            s=60,
            c="tab:red",
            label="baseline",
            zorder=4,
        )
        gens = wp.history[-1].generation if wp.history else 0
        ax.set_title(f"width {w}: {len(wp.evaluated)} evaluated, {gens} generations", fontsize=9)
        ax.set_xlabel("size (MB)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("PSNR vs reference (dB)")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title)
    out = Path(path)
    _save(fig, out)
    return out


def plot_indicators(profile: SceneProfile, path: Path | str, title: str = "") -> Path:
    """The convergence indicators per generation, one line per width (paper Fig. 12)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [
        ("hypervolume", "hypervolume (MB·dB)", 1e-6),
        ("max_quality", "max quality (dB)", 1.0),
        ("min_quality", "min quality (dB)", 1.0),
        ("max_size", "max size (MB)", 1e-6),
        ("min_size", "min size (MB)", 1e-6),
        ("clusters", "DBSCAN clusters", 1.0),
    ]
    fig, axes = plt.subplots(2, 3, figsize=(12, 6), squeeze=False, layout="constrained")
    for ax, (key, label, scale) in zip(axes.flat, names, strict=True):
        for w in sorted(profile.widths):
            h = profile.widths[w].history
            ax.plot(
                [x.generation for x in h],
                [getattr(x, key) * scale for x in h],
                marker=".",
                label=f"width {w}",
            )
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("generation")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    out = Path(path)
    _save(fig, out)
    return out
