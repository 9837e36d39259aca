"""Progress bars for the commands' long work: sinks for the library's ``progress`` callbacks.

Each sink draws tqdm bars (``offline/runtime/progress.py``: on stderr, silent when it is
not a terminal) and creates a bar at its first event, when the total is known. tqdm is
imported when a sink is made, so that importing this module stays lean.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def _bar(total: int, desc: str, unit: str) -> Any:
    from nerfhub.offline.runtime.progress import progress_bar

    return progress_bar(total, desc, unit)


def _move(bar: Any, done: int, total: int) -> None:
    bar.total = total
    bar.update(done - bar.n)


class Bars:
    """Progress sinks whose bars ``close()`` (or the ``with`` block's end) closes."""

    def __init__(self) -> None:
        self._bars: dict[str, Any] = {}

    def _get(self, key: str, total: int, desc: str, unit: str) -> Any:
        bar = self._bars.get(key)
        if bar is None:
            bar = self._bars[key] = _bar(total, desc, unit)
        return bar

    def counter(self, desc: str, unit: str = "it") -> Callable[[int, int], None]:
        """A ``progress(done, total)`` sink drawing one bar."""

        def on_progress(done: int, total: int) -> None:
            _move(self._get(desc, total, desc, unit), done, total)

        return on_progress

    def profiling(self) -> Callable[[str, int, int], None]:
        """A ``progress(what, done, total)`` sink of profiling: one bar per ``what``."""

        def on_progress(what: str, done: int, total: int) -> None:
            key = f"profiling: {what}"
            _move(self._get(key, total, key, "step"), done, total)

        return on_progress

    def training(self) -> Callable[[str, int, int, dict[str, Any]], None]:
        """A ``progress(stage, done, total, info)`` sink of training: one bar per stage
        (the one before closed when the next starts), with the loss, PSNR, width and
        resolution of ``info`` beside it."""

        def on_progress(stage: str, done: int, total: int, info: dict[str, Any]) -> None:
            key = f"training: {stage}"
            bar = self._bars.get(key)
            if bar is None:
                self.close()
                bar = self._get(key, total, stage, "step")
            _move(bar, done, total)
            shown = {
                k: (f"{v:.4g}" if isinstance(v, float) else v)
                for k, v in info.items()
                if k in ("loss", "psnr", "width", "res")
            }
            bar.set_postfix(shown, refresh=False)
            if done >= total:
                bar.close()

        return on_progress

    def close(self) -> None:
        for bar in self._bars.values():
            bar.close()

    def __enter__(self) -> Bars:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
