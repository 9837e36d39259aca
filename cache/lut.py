"""The smoothness lookup table: per device class, model width → measured fps (paper §3.2.1).

The paper reduces the design space by fixing the MLP width to the *critical width*, the
largest width a device still renders at the target frame rate. Which width that is depends
on the device and the scene type (paper Fig. 3, 21), so the server keeps a table per
(device class, scene type) built from the browser client's benchmark reports
(docs/formats.md § Smoothness LUT). One report is one client's run::

    {"device_class": "pixel-7", "scene_type": "synthetic",
     "fps": {"16": 88.1, "32": 61.0, "48": 44.9, "64": 33.2},
     "duration_s": 12.5, "canvas": [800, 800], "user_agent": "Chrome 126 Android"}

Reports are untrusted input: :func:`validate_report` bounds every part and names the JSON
path at fault. :class:`LUTStore` persists them under ``root/lut/``::

    lut/<device_class>.json   {"schema": 1, "device_class", "scene_types": {type: {"reports":
                              [...], "rejected": n, "updated": iso}}}, replaced atomically
    lut/<device_class>.lock   the flock serializing that class's writers (never deleted)

It keeps the last :data:`KEEP_REPORTS` accepted reports per (device class, scene type) and
serves the per-width MEDIAN of them: one odd client (a throttled laptop, a background tab)
moves a median little, and the window lets the table follow browser and driver updates.

Outlier rule: once a width has :data:`OUTLIER_MIN_SAMPLES` or more accepted samples, a
report whose fps for that width is more than :data:`OUTLIER_FACTOR` times above or below
the current median for that width is rejected as a whole (it is counted, not stored).
Widths with fewer samples are not checked, so the first reports always get in. Known
limit: if the first reports of a class are all wrong in the same way, later honest
reports are rejected until an operator removes the file.

A device class nobody has benchmarked has no table; negotiation then falls back to the
narrowest width (the fastest) and asks the client to benchmark. :data:`SEED_FPS_16` and
:func:`seed_fps` give the frame rate assumed for such a device where a number is needed
(the first-frame term of the latency estimate): a power law fitted to the slowest device
measured, software WebGL on a few CPU cores (docs/facts.md § Headless Chromium and
SwiftShader, "A slow device class"), ``seed_fps(w) = SEED_FPS_16·(16/w)^1.4``, which
extends to other widths.

Standard library only (the lean server imports this).
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import statistics
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import MappingProxyType
from typing import NoReturn

from nerfhub.atomic import atomic_write_text
from nerfhub.cache.locking import exclusive_lock
from nerfhub.cache.schema import SCENE_TYPES
from nerfhub.cache.store import StoreWriteError
from nerfhub.cache.validate import JSONPathError, JSONRules
from nerfhub.errors import NerfhubError

__all__ = [
    "DEVICE_CLASS_RULE",
    "KEEP_REPORTS",
    "LUT_SCHEMA",
    "MAX_FPS",
    "MAX_STRING",
    "MAX_WIDTH",
    "MAX_WIDTHS",
    "OUTLIER_FACTOR",
    "OUTLIER_MIN_SAMPLES",
    "SEED_FPS_16",
    "LUTCorrupt",
    "LUTError",
    "LUTReport",
    "LUTStore",
    "LUTUpdate",
    "SceneLUT",
    "check_device_class",
    "report_json",
    "seed_fps",
    "seed_table",
    "validate_report",
]

LUT_SCHEMA = 1
#: Accepted reports kept per (device class, scene type); the median is over these.
KEEP_REPORTS = 50
#: A report is an outlier when some width's fps is more than this factor from the median...
OUTLIER_FACTOR = 3.0
#: ...of a width that already has at least this many accepted samples.
OUTLIER_MIN_SAMPLES = 3
#: Bounds on one report (a body is also size-capped by the server).
MAX_WIDTHS = 16
MAX_WIDTH = 1024
MAX_FPS = 1000.0
MAX_STRING = 200
MAX_DURATION_S = 3600.0
MAX_CANVAS = 16384
#: fps of width 16 on the slowest device measured (see the module docstring).
SEED_FPS_16 = 28.0
_SEED_EXPONENT = 1.4

DEVICE_CLASS_RULE = "1-48 characters from a-z 0-9 -, starting with a letter or digit"
#: Device class ids: they name a file here and a cache key in front of the server.
DEVICE_CLASS = re.compile(r"[a-z0-9][a-z0-9-]{0,47}", re.ASCII)
_WIDTH_KEY = re.compile(r"[1-9][0-9]{0,3}", re.ASCII)
_PLAIN_KEY = re.compile(r"[A-Za-z0-9_-]{1,40}", re.ASCII)
_REPORT_KEYS = ("device_class", "scene_type", "fps", "duration_s", "canvas", "user_agent")


class LUTError(JSONPathError):
    """A benchmark report (or device class) that does not match the rules; ``path`` is at fault."""


# a report comes from any browser: its values are quoted in ASCII, and cut shorter
_RULES = JSONRules(LUTError, "report", quote=ascii, limit=40)
_show = _RULES.show
_kind = _RULES.kind


def _fail(path: str, problem: str) -> NoReturn:
    _RULES.fail(path, problem)


class LUTCorrupt(NerfhubError):  # noqa: N818 (names what happened)
    """A stored LUT file that cannot be read back (damage, a manual edit)."""

    http_status = 500
    exit_code = 1


@dataclass(frozen=True, slots=True)
class LUTReport:
    """One client's benchmark run, validated (see :func:`validate_report`)."""

    device_class: str
    scene_type: str
    #: model width → measured fps, 1..16 widths
    fps: Mapping[int, float]
    #: how long the benchmark ran
    duration_s: float
    #: the canvas it rendered, ``(width, height)`` in CSS pixels × devicePixelRatio
    canvas: tuple[int, int]
    #: a short label of the browser / OS, for people reading the table; not parsed
    user_agent: str = ""


@dataclass(frozen=True, slots=True)
class SceneLUT:
    """The table of one (device class, scene type)."""

    #: width → median fps over the accepted reports that measured it
    fps: Mapping[int, float]
    #: width → how many accepted reports measured it
    samples: Mapping[int, int]
    #: accepted reports in the window (≤ :data:`KEEP_REPORTS`)
    reports: int
    #: reports refused as outliers, ever
    rejected: int
    #: when the last report was accepted (ISO 8601, UTC), "" if never
    updated: str


@dataclass(frozen=True, slots=True)
class LUTUpdate:
    """What :meth:`LUTStore.add` did with a report."""

    accepted: bool
    #: why, in words (the outlier's width, fps and median when refused)
    reason: str
    #: the table of the report's (device class, scene type) after the call
    table: SceneLUT


def check_device_class(text: object, *, path: str = "device_class") -> str:
    """``text`` if it is a device class id (:data:`DEVICE_CLASS_RULE`), else :class:`LUTError`."""
    if not isinstance(text, str) or DEVICE_CLASS.fullmatch(text) is None:
        _fail(path, f"{_show(text)} is not a device class: use {DEVICE_CLASS_RULE}")
    return text


def seed_fps(width: int) -> float:
    """The fps assumed for ``width`` on a device with no table (module docstring)."""
    return SEED_FPS_16 * math.pow(16.0 / width, _SEED_EXPONENT)


def seed_table(widths: Iterable[int]) -> dict[int, float]:
    """:func:`seed_fps` for each of ``widths``."""
    return {w: seed_fps(w) for w in widths}


def validate_report(obj: object, *, device_class: str | None = None) -> LUTReport:
    """Check a decoded JSON report; return it as a :class:`LUTReport`.

    ``device_class``: the class the report is posted for (the URL's); the body may then
    omit ``device_class``, and must agree when it has one. Raises :class:`LUTError`
    naming the first wrong JSON path (``fps.32: expected a number in (0, 1000], got -1``).
    """
    if not isinstance(obj, Mapping):
        _fail("", f"expected a JSON object, got {_kind(obj)}")
    for key in obj:
        if key not in _REPORT_KEYS:
            _fail(_show_key(key), f"unknown key (allowed: {', '.join(_REPORT_KEYS)})")
    if device_class is not None:
        check_device_class(device_class, path="device class")
        given = obj.get("device_class", device_class)
        if given != device_class:
            _fail("device_class", f"{_show(given)} differs from the URL's {device_class!r}")
    for key in ("device_class", "scene_type", "fps", "duration_s", "canvas"):
        if key not in obj and not (key == "device_class" and device_class is not None):
            _fail(key, "required key is missing")
    dclass = check_device_class(obj.get("device_class", device_class))
    scene_type = obj["scene_type"]
    if scene_type not in SCENE_TYPES:
        _fail("scene_type", f"expected one of {', '.join(SCENE_TYPES)}, got {_kind(scene_type)}")
    return LUTReport(
        device_class=dclass,
        scene_type=str(scene_type),
        fps=_fps_table(obj["fps"], "fps"),
        duration_s=_number(obj["duration_s"], "duration_s", MAX_DURATION_S),
        canvas=_canvas(obj["canvas"], "canvas"),
        user_agent=_label(obj.get("user_agent", ""), "user_agent"),
    )


class LUTStore:
    """Benchmark reports and their median tables under ``root/lut/`` (module docstring).

    Writers of one device class are serialized by an exclusive ``flock`` (threads and
    processes on one host); files are replaced atomically, so readers take no lock.
    :meth:`table` caches what it parsed and re-reads when the file's (inode, mtime, size)
    changes: one ``stat`` per call, not a JSON parse. (Another process's write can go
    unseen only if it reused the inode, the size and the clock tick of the file it
    replaced; the next write then shows.)
    """

    def __init__(
        self,
        root: Path | str,
        *,
        keep: int = KEEP_REPORTS,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if keep < 1:
            raise ValueError(f"keep must be at least 1, got {keep}")
        self.root = Path(root)
        self.dir = self.root / "lut"
        self.keep = keep
        self._clock = clock
        self._cache: dict[str, tuple[tuple[int, int, int], dict[str, SceneLUT]]] = {}

    def __repr__(self) -> str:
        return f"LUTStore({str(self.root)!r})"

    def device_classes(self) -> list[str]:
        """The device classes that have a table, sorted."""
        if not self.dir.is_dir():
            return []
        names = (e.name.removesuffix(".json") for e in self.dir.iterdir())
        return sorted(n for n in names if DEVICE_CLASS.fullmatch(n))

    def table(self, device_class: str) -> dict[str, dict[int, float]]:
        """``{scene_type: {width: median fps}}`` of ``device_class``; ``{}`` if none."""
        return {t: dict(s.fps) for t, s in self.summary(device_class).items()}

    def summary(self, device_class: str) -> dict[str, SceneLUT]:
        """Per scene type: medians, sample counts, report counts and last update."""
        path = self._path(check_device_class(device_class))
        try:
            st = path.stat()
        except FileNotFoundError:
            return {}
        stamp = (st.st_ino, st.st_mtime_ns, st.st_size)
        cached = self._cache.get(device_class)
        if cached is not None and cached[0] == stamp:
            return dict(cached[1])
        doc = self._load(device_class)
        tables = {t: _summarize(*entry) for t, entry in doc.items()}
        self._cache[device_class] = (stamp, tables)
        return dict(tables)

    def add(self, report: LUTReport) -> LUTUpdate:
        """Accept ``report`` into its table unless it is an outlier (module docstring)."""
        dclass = check_device_class(report.device_class)
        with self._locked(dclass):
            doc = self._load(dclass)
            reports, rejected, updated = doc.get(report.scene_type, ([], 0, ""))
            outlier = _outlier(report, reports)
            if outlier is not None:
                rejected += 1
                reason = f"rejected as an outlier: {outlier}"
            else:
                updated = datetime.fromtimestamp(self._clock(), UTC).isoformat(
                    timespec="milliseconds"
                )
                reports = [*reports, report][-self.keep :]
                reason = f"accepted ({len(reports)} reports in the window)"
            doc[report.scene_type] = (reports, rejected, updated)
            self._save(dclass, doc)
            self._cache.pop(dclass, None)
        return LUTUpdate(
            accepted=outlier is None, reason=reason, table=_summarize(reports, rejected, updated)
        )

    # -- files -----------------------------------------------------------------------------

    def _path(self, device_class: str) -> Path:
        return self.dir / f"{device_class}.json"

    def _load(self, device_class: str) -> dict[str, tuple[list[LUTReport], int, str]]:
        path = self._path(device_class)
        try:
            raw = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return {}
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise LUTCorrupt(f"LUT file lut/{path.name} is unreadable: {exc}") from exc
        try:
            return _parse_file(raw, device_class)
        except (LUTError, AttributeError, KeyError, TypeError, ValueError) as exc:
            raise LUTCorrupt(f"LUT file lut/{path.name} is damaged: {exc}") from exc

    def _save(self, device_class: str, doc: dict[str, tuple[list[LUTReport], int, str]]) -> None:
        body = {
            "schema": LUT_SCHEMA,
            "device_class": device_class,
            "scene_types": {
                t: {
                    "reports": [_report_json(r) for r in reports],
                    "rejected": rejected,
                    "updated": updated,
                }
                for t, (reports, rejected, updated) in sorted(doc.items())
            },
        }
        try:
            atomic_write_text(self._path(device_class), json.dumps(body, indent=1) + "\n")
        except OSError as exc:
            raise StoreWriteError.from_os_error(
                self.root, f"the LUT of device class {device_class!r}", exc
            ) from exc

    def _locked(self, device_class: str) -> contextlib.AbstractContextManager[None]:
        return exclusive_lock(
            self.dir / f"{device_class}.lock",
            root=self.root,
            what=f"the LUT lock of device class {device_class!r}",
        )


# -- the median table and the outlier rule ----------------------------------------------------


def _summarize(reports: list[LUTReport], rejected: int, updated: str) -> SceneLUT:
    per_width: dict[int, list[float]] = {}
    for r in reports:
        for w, f in r.fps.items():
            per_width.setdefault(w, []).append(f)
    widths = sorted(per_width)
    return SceneLUT(
        fps=MappingProxyType({w: statistics.median(per_width[w]) for w in widths}),
        samples=MappingProxyType({w: len(per_width[w]) for w in widths}),
        reports=len(reports),
        rejected=rejected,
        updated=updated,
    )


def _outlier(report: LUTReport, reports: list[LUTReport]) -> str | None:
    """Why ``report`` is an outlier against ``reports``, or None if it is not."""
    for w, f in sorted(report.fps.items()):
        seen = [r.fps[w] for r in reports if w in r.fps]
        if len(seen) < OUTLIER_MIN_SAMPLES:
            continue
        median = statistics.median(seen)
        if f > median * OUTLIER_FACTOR or f * OUTLIER_FACTOR < median:
            return (
                f"width {w} at {f:g} fps is more than {OUTLIER_FACTOR:g}× away from "
                f"the median {median:g} fps of {len(seen)} reports"
            )
    return None


# -- the stored file --------------------------------------------------------------------------


def report_json(r: LUTReport) -> dict[str, object]:
    """``r`` as the JSON body :func:`validate_report` accepts (an edge forwards it so)."""
    return {"device_class": r.device_class, "scene_type": r.scene_type, **_report_json(r)}


def _report_json(r: LUTReport) -> dict[str, object]:
    return {
        "fps": {str(w): f for w, f in sorted(r.fps.items())},
        "duration_s": r.duration_s,
        "canvas": list(r.canvas),
        "user_agent": r.user_agent,
    }


def _parse_file(raw: object, device_class: str) -> dict[str, tuple[list[LUTReport], int, str]]:
    if not isinstance(raw, dict) or raw.get("schema") != LUT_SCHEMA:
        raise ValueError(f"expected an object with schema {LUT_SCHEMA}")
    if raw.get("device_class") != device_class:
        raise ValueError(f"it is for device class {raw.get('device_class')!r}")
    out: dict[str, tuple[list[LUTReport], int, str]] = {}
    for scene_type, entry in raw["scene_types"].items():
        reports = [
            validate_report({**r, "scene_type": scene_type}, device_class=device_class)
            for r in entry["reports"]
        ]
        rejected = entry["rejected"]
        updated = entry["updated"]
        if not isinstance(rejected, int) or not isinstance(updated, str):
            raise ValueError(f"scene_types.{scene_type}: bad rejected/updated")
        out[scene_type] = (reports, rejected, updated)
    return out


# -- primitives -------------------------------------------------------------------------------


def _fps_table(value: object, path: str) -> dict[int, float]:
    if not isinstance(value, Mapping):
        _fail(path, f"expected an object of width → fps, got {_kind(value)}")
    if not value:
        _fail(path, "expected at least one width")
    if len(value) > MAX_WIDTHS:
        _fail(path, f"expected at most {MAX_WIDTHS} widths, got {len(value)}")
    out: dict[int, float] = {}
    for key, fps in value.items():
        width = _width_key(key, path)
        if width in out:
            _fail(f"{path}.{width}", "width given twice")
        out[width] = _number(fps, f"{path}.{width}", MAX_FPS)
    return dict(sorted(out.items()))


def _width_key(key: object, path: str) -> int:
    if isinstance(key, int) and not isinstance(key, bool):
        width = key
    elif isinstance(key, str) and _WIDTH_KEY.fullmatch(key):
        width = int(key)
    else:
        _fail(f"{path}.{_show_key(key)}", f"expected a width from 1 to {MAX_WIDTH}")
    if not 1 <= width <= MAX_WIDTH:
        _fail(f"{path}.{_show_key(key)}", f"expected a width from 1 to {MAX_WIDTH}")
    return width


def _number(value: object, path: str, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        _fail(path, f"expected a number in (0, {hi:g}], got {_kind(value)}")
    number = float(value)
    if not (math.isfinite(number) and 0.0 < number <= hi):
        _fail(path, f"expected a number in (0, {hi:g}], got {_kind(value)}")
    return number


def _canvas(value: object, path: str) -> tuple[int, int]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        _fail(path, f"expected [width, height], got {_kind(value)}")
    out: list[int] = []
    for i, side in enumerate(value):
        if isinstance(side, bool) or not isinstance(side, int) or not 1 <= side <= MAX_CANVAS:
            _fail(f"{path}[{i}]", f"expected an integer from 1 to {MAX_CANVAS}, got {_kind(side)}")
        out.append(side)
    return out[0], out[1]


def _label(value: object, path: str) -> str:
    if not isinstance(value, str):
        _fail(path, f"expected a string, got {_kind(value)}")
    if len(value) > MAX_STRING:
        _fail(path, f"expected at most {MAX_STRING} characters, got {len(value)}")
    if not value.isprintable():
        _fail(path, f"expected printable characters, got {_show(value)}")
    return value


def _show_key(key: object) -> str:
    """A key as it goes into a JSON path: bare when harmless, escaped and cut otherwise."""
    if isinstance(key, str) and _PLAIN_KEY.fullmatch(key):
        return key
    return _show(key)
