"""Device classes of the end-to-end benchmark: this machine's browser, measured, and
*simulated* classes from LUT files (fps per MLP width per scene type, with their source).

The packaged LUT files are package data (``devices/*.json``), found through
``importlib.resources``, so that an installed nerfhub runs the benchmark as a checkout does.
A simulated class's first-frame render time and fps are its LUT's (1/fps of the variant's
width) in place of the measuring browser's.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from importlib.resources.abc import Traversable

import numpy as np

from nerfhub.errors import InputError

MEASURED_DEVICE = "this-browser"
MEASURED_SOURCE = "measured in this machine's Chromium (SwiftShader)"


@dataclass(frozen=True)
class DeviceClass:
    """A device class the server negotiates for (``NeRF-Device-Class``)."""

    id: str
    label: str
    simulated: bool
    source: str = MEASURED_SOURCE
    #: scene type → {width: fps}
    tables: dict[str, dict[int, float]] = field(default_factory=dict)

    def fps(self, scene_type: str, width: int) -> float:
        """The LUT's fps at ``width``; log-log interpolation between listed widths."""
        table = self.tables.get(scene_type)
        if not table:
            raise InputError(f"device {self.id}: no LUT for scene type {scene_type!r}")
        if width in table:
            return table[width]
        ws = sorted(table)
        lo = max([w for w in ws if w < width], default=ws[0])
        hi = min([w for w in ws if w > width], default=ws[-1])
        if lo == hi:
            lo, hi = (ws[-2], ws[-1]) if width > ws[-1] else (ws[0], ws[1])
        k = np.log(table[hi] / table[lo]) / np.log(hi / lo)
        return float(table[lo] * (width / lo) ** k)


def measured_device() -> DeviceClass:
    """This machine's Chromium, measured end to end."""
    return DeviceClass(MEASURED_DEVICE, "this machine's Chromium", simulated=False)


def load_device(path: Traversable) -> DeviceClass:
    """A simulated class from its LUT file (a path, or a packaged ``Traversable``)."""
    try:
        doc = json.loads(path.read_text())
        tables = {st: {int(w): float(f) for w, f in t.items()} for st, t in doc["fps"].items() if t}
        dev = DeviceClass(
            id=str(doc["id"]),
            label=str(doc.get("label", doc["id"])),
            simulated=True,
            source=str(doc["source"]),
            tables=tables,
        )
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"{path}: not a device LUT file ({exc})") from exc
    if any(len(t) < 2 for t in tables.values()):
        raise InputError(f"{path}: every scene type needs fps for at least two widths")
    return dev


def packaged_device_files() -> list[Traversable]:
    """The LUT files shipped with nerfhub (``devices/*.json``), by name."""
    folder = resources.files(__package__).joinpath("devices")
    return sorted((f for f in folder.iterdir() if f.name.endswith(".json")), key=lambda f: f.name)


def device_classes(files: Sequence[Traversable] | None = None) -> list[DeviceClass]:
    """The measured class, then one simulated class per LUT file (default: the packaged)."""
    found = packaged_device_files() if files is None else files
    return [measured_device(), *(load_device(f) for f in found)]
