"""A representation's views rendered to PNG files, as the viewer draws them (``nerfhub render``).

``render_views`` takes the cameras of one split, from a dataset folder (at the dataset
downscale that matches the representation's own cameras, so that renders and ground truth
have one size) or from the representation, renders every K-th one with the reference
renderer (``offline/render/reference.py``), and writes ``OUT/<image name>.png`` for each,
``render.json`` (what was rendered) and, scored against the dataset's images,
``scores.json``. The folder appears complete or not at all.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from nerfhub.atomic import atomic_directory
from nerfhub.errors import InputError
from nerfhub.offline.data.dataset import Frame
from nerfhub.offline.data.images import write_png
from nerfhub.offline.data.load import load_dataset
from nerfhub.offline.render.metrics import SetScores, score_set
from nerfhub.offline.render.reference import SceneRenderer
from nerfhub.offline.scene.representation import Representation


@dataclass(frozen=True)
class RenderedViews:
    """What ``render_views`` wrote."""

    out: Path
    split: str
    views: int
    width: int
    bits: int
    #: PSNR/SSIM against the dataset's images (None: not scored)
    scores: SetScores | None
    seconds: float


def stored_frames(rep: Representation, split: str, label: str) -> tuple[Frame, ...]:
    """The representation's own cameras of ``split`` (``label`` names it in the error)."""
    frames = tuple(f for f in rep.frames if f.split == split)
    if not frames:
        known = sorted({f.split for f in rep.frames}) or ["none"]
        raise InputError(
            f"{label}: the representation stores no {split!r} cameras "
            f"(it has: {', '.join(known)}); pass --data DATA_DIR to take cameras from a dataset"
        )
    return frames


def matching_downscale(data: Path, rep_frames: tuple[Frame, ...], split: str) -> int:
    """The dataset downscale that gives the resolution the representation was trained at
    (its stored cameras), so renders are scored against images of their own size."""
    header = load_dataset(data, splits=(split,), load_images=False)
    stored = [f.camera for f in rep_frames if f.split == split]
    if not stored or stored[0].width >= header.width:
        return 1
    factor = header.width // stored[0].width
    if header.width // factor != stored[0].width:
        raise InputError(
            f"{data}: its {header.width}px images do not downscale to the representation's "
            f"{stored[0].width}px cameras by an integer factor"
        )
    return factor


def render_views(
    rep: Representation,
    out: Path,
    *,
    source: str,
    label: str,
    split: str = "test",
    every: int = 1,
    width: int | None = None,
    bits: int = 8,
    data: Path | None = None,
    score: bool = False,
    native: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> RenderedViews:
    """Render every ``every``-th view of ``split`` at MLP ``width`` (None: the widest) and
    feature bit depth ``bits`` into ``out``; cameras from ``data`` when given, else the
    representation's own (``label`` names the representation in errors, ``source`` in
    ``render.json``). ``score`` (needs ``data``) scores the renders against its images.
    ``data``'s images are taken at the resolution the representation was trained at, or with
    ``native`` at their own (a 400²-trained scene scored at 800² against the originals)."""
    targets: NDArray[np.float32] | None = None
    if data is not None:
        factor = 1 if native else matching_downscale(data, rep.frames, split)
        ds = load_dataset(data, splits=(split,), load_images=score, downscale=factor)
        views = ds.split(split)
        frames = views.frames
        targets = views.images
    else:
        frames = stored_frames(rep, split, label)
    picked = list(range(0, len(frames), every))
    renderer = SceneRenderer.for_variant(rep, width=width, bits=bits)
    mlp_width = renderer.mlp.width
    images = []
    scores = None
    t0 = time.perf_counter()
    with atomic_directory(out) as tmp:
        for done, k in enumerate(picked, 1):
            frame = frames[k]
            rgb = renderer.render(frame.camera).rgb
            write_png(tmp / frame.image_name, rgb)
            images.append(rgb)
            if progress is not None:
                progress(done, len(picked))
        manifest: dict[str, object] = {
            "representation": source,
            "width": mlp_width,
            "bits": bits,
            "split": split,
            "every": every,
            "views": [frames[k].image_name for k in picked],
            "seconds": time.perf_counter() - t0,
        }
        if targets is not None:
            scores = score_set(images, (targets[k] for k in picked))
            manifest["scores"] = scores.to_json()
            (tmp / "scores.json").write_text(json.dumps(scores.to_json(), indent=1))
        (tmp / "render.json").write_text(json.dumps(manifest, indent=1))
    return RenderedViews(out, split, len(picked), mlp_width, bits, scores, time.perf_counter() - t0)
