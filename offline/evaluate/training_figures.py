"""The data of the paper's Figs. 23 and 24 for a trained model (issues 3 and 7).

- Fig. 23 (paper §5.3, "Benefits of constrained progressive training"): test-view PSNR of
  the progressively trained model at every width next to the baseline's (width 16); taken
  from the training report's evaluation (``train_report.json``, every 8th synthetic test
  view, all of LLFF's held-out views).
- Fig. 24 ("Benefits of selected MLP fine-tuning"): PSNR of the ``d``-bit atlas rendered
  with the SMF-tuned MLP and with the plain (sliced master) MLP, per width and bit depth
  (paper §3.1.2), on ground-truth test views rendered by the reference renderer.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def smf_table(
    rep_dir: Path,
    data: Path,
    factor: int,
    every: int,
    widths: Sequence[int] = (16, 64),
    bits: Sequence[int] = (1, 2, 3, 4),
) -> dict[str, Any]:
    """``{"views": N, "cells": {"W:D": {plain_db, tuned_db, gain_db}}}``: mean PSNR over
    every ``every``-th test view of ``data`` (at ``1/factor`` resolution) with and without
    SMF."""
    from nerfhub.offline.data.load import load_dataset
    from nerfhub.offline.render.metrics import psnr
    from nerfhub.offline.render.reference import SceneRenderer
    from nerfhub.offline.scene.atlas import truncate_bits
    from nerfhub.offline.scene.representation import Representation

    rep = Representation.load(rep_dir)
    test = load_dataset(data, splits=("test",), downscale=factor).split("test")
    assert test.images is not None
    picked = range(0, len(test.frames), every)
    table: dict[str, Any] = {}
    for w in widths:
        for d in bits:
            tuned = SceneRenderer.for_variant(rep, width=w, bits=d)
            plain = SceneRenderer(rep.mesh, truncate_bits(rep.atlas, d), rep.mlp.master.sliced(w))
            pt = np.mean(
                [psnr(tuned.render(test.frames[k].camera).rgb, test.images[k]) for k in picked]
            )
            pp = np.mean(
                [psnr(plain.render(test.frames[k].camera).rgb, test.images[k]) for k in picked]
            )
            table[f"{w}:{d}"] = {
                "plain_db": float(pp),
                "tuned_db": float(pt),
                "gain_db": float(pt - pp),
            }
    return {"views": len(picked), "every": every, "cells": table}


def figures(
    train_dir: Path, *, smf: bool = True, smf_every: int | None = None
) -> dict[str, Any] | None:
    """Figs. 23 and 24 of the model trained in ``train_dir`` (``nerfhub train --out`` or a
    store's ``work/NAME/train``); ``None`` when it has no evaluated report. Fig. 24 is
    skipped (``None``) with ``smf=False`` or when the dataset is no longer where the report
    says (a relative path is taken from the working folder, then from the repository)."""
    report_path = train_dir / "train_report.json"
    if not report_path.exists():
        return None
    report = json.loads(report_path.read_text())
    ev = report.get("eval") or {}
    model = ev.get("model")
    if not model:
        return None
    fig23 = {
        "views": int(model["views"]),
        "model": {w: float(s["psnr_db"]) for w, s in model.items() if w != "views"},
        "baseline": float(ev["baseline"]["16"]["psnr_db"]) if "baseline" in ev else None,
    }
    out: dict[str, Any] = {"fig23": fig23, "fig24": None}
    data = Path(report["dataset"])
    if not data.is_absolute() and not data.is_dir():
        data = Path(__file__).resolve().parents[2] / data
    if smf and (train_dir / "model").is_dir() and data.is_dir():
        synthetic = report["scene_type"] == "synthetic"
        every = smf_every or (25 if synthetic else 1)
        widths = [int(w) for w in report["widths"]]
        out["fig24"] = smf_table(
            train_dir / "model",
            data,
            int(report["downscale"]),
            every,
            widths=(min(widths), max(widths)),
        )
    return out
