"""Progress bars for long offline work (tqdm on stderr; silent when not a terminal
unless ``NERFHUB_PROGRESS=1``)."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any

from tqdm import tqdm

#: a training loop's progress: ``(step, total steps, metrics)``
StepProgress = Callable[[int, int, dict[str, Any]], None]
#: the training pipeline's progress: ``(stage, done, total, metrics)``
StageProgress = Callable[[str, int, int, dict[str, Any]], None]
#: a search's progress: ``(what, done, total)``, what being "generations" or "exact"
SearchProgress = Callable[[str, int, int], None]


def progress_bar(total: int, desc: str, unit: str = "it") -> tqdm[Any]:
    """A tqdm bar on stderr, drawn only where a terminal (or ``NERFHUB_PROGRESS=1``) sees it."""
    forced = os.environ.get("NERFHUB_PROGRESS")
    disable = (not sys.stderr.isatty()) if forced is None else forced in ("0", "")
    return tqdm(total=total, desc=desc, unit=unit, disable=disable, dynamic_ncols=True)


def callback(bar: tqdm[Any]) -> Callable[[int, int], None]:
    """A ``progress(done, total)`` callable that moves ``bar`` to ``done``."""

    def update(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    return update
