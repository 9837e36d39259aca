"""One scene's run of the end-to-end benchmark: what it loads (``SceneRun``), which loads
need the 5 s fps window, and the dataset image its frames are scored against.

A load's numbers depend only on the variant fetched and the network, so for every
(network, repetition) each *distinct* variant the contexts negotiate is loaded once, and
every context then reports the loads of its variant (docs/architecture.md, evaluation).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.offline.evaluate.e2e.config import (
    FPS_GROUPS,
    PAPER_EQUIVALENT,
    ContextPreset,
    NetworkConditions,
)
from nerfhub.offline.evaluate.e2e.devices import DeviceClass
from nerfhub.offline.evaluate.e2e.loads import JSONObject, LoadRecord, Negotiated
from nerfhub.offline.evaluate.e2e.results import ReferenceFrame


@dataclass
class SceneRun:
    """The settings of one scene's loads and, as they are made, their results."""

    name: str
    store: Path
    #: the scene's catalog as the server serves it (docs/formats.md)
    catalog: dict[str, Any]
    networks: dict[str, NetworkConditions]
    devices: list[DeviceClass]
    contexts: list[ContextPreset]
    reps: int
    loads: list[LoadRecord] = field(default_factory=list)
    #: ``DEVICE/CONTEXT`` → the server's choice
    negotiation: dict[str, Negotiated] = field(default_factory=dict)
    reference: ReferenceFrame | None = None
    gt: NDArray[np.float32] | None = None
    gt_source: str | None = None
    benchmark: JSONObject | None = None
    training: JSONObject | None = None

    @property
    def scene_type(self) -> str:
        return str(self.catalog["scene"]["type"])

    @property
    def headline_net(self) -> str:
        """The network of the headline and of the paper's targets."""
        return PAPER_EQUIVALENT if PAPER_EQUIVALENT in self.networks else next(iter(self.networks))

    @property
    def sweep_net(self) -> str:
        """The network the fps and tolerance sweeps (Figs. 17, 18) run on."""
        return self.headline_net

    def chosen(self, device: DeviceClass, context: ContextPreset | str) -> Negotiated:
        """What the server negotiated for ``device`` in ``context``."""
        name = context if isinstance(context, str) else context.name
        return self.negotiation[f"{device.id}/{name}"]

    def measured_fps_needed(self, variant: str) -> bool:
        """Whether a load of ``variant`` on the sweep network needs its 5 s fps window: a
        measured device class negotiated it in a context whose fps is reported (or it is the
        baseline); simulated classes take fps from their LUT. The tolerance sweep reports
        none (Fig. 18 is latency, quality and size: the paper notes that the tolerance does
        not change the rendering speed), so a variant only it chose loads without the
        window. Loads on the other networks never need it (``stats.points`` reuses the sweep
        network's fps)."""
        if variant == "baseline":
            return True
        return any(
            not dev.simulated
            and any(g in FPS_GROUPS for g in ctx.groups)
            and self.chosen(dev, ctx).variant == variant
            for dev in self.devices
            for ctx in self.contexts
        )


def ground_truth(
    catalog: dict[str, Any], view: tuple[str, int], roots: list[Path]
) -> tuple[NDArray[np.float32] | None, str | None]:
    """The dataset image of ``view`` at the catalog camera's size, if the dataset is here:
    under the provenance's dataset folder, or (a relative one) under one of ``roots``."""
    dataset = (catalog.get("provenance") or {}).get("dataset")
    cam = next(
        (c for c in catalog["cameras"] if c["split"] == view[0] and int(c["index"]) == view[1]),
        None,
    )
    if not dataset or cam is None:
        return None, None
    folders = [Path(dataset)] + (
        [] if Path(dataset).is_absolute() else [r / dataset for r in roots]
    )
    path = next((f / cam["image"] for f in folders if (f / cam["image"]).exists()), None)
    if path is None:
        return None, None
    from nerfhub.offline.data.images import read_composited, read_image_size

    w, h = read_image_size(path)
    factor = w // int(cam["width"])
    if factor < 1 or w != factor * int(cam["width"]) or h != factor * int(cam["height"]):
        return None, None
    rgb, _ = read_composited(path, factor)
    return rgb, str(path)
