"""The catalog document: its schema, validation and canonical bytes.

A catalog is the one JSON document that describes a built scene: its type and resolution,
the MLP widths, the quality reference, the baseline variant, each width's Pareto front of
variants (knobs, quality, size, blobs by role), the dataset's cameras and the build's
provenance. The server negotiates from it (docs/serving.md) without touching anything
else, so a malformed catalog must be stopped here, at publish time, with the exact JSON
path that is wrong (``variants.16[3].size_bytes: expected a non-negative integer``).

Validation returns a normalized copy (tuples become lists, quality numbers become floats,
optional quality fields become ``null``), so that documents that compare equal serialize
to the same canonical bytes and therefore to the same blob. The field-by-field reference
is ``docs/formats.md`` § Store and catalog.

Standard library only (the lean server imports this).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal, NoReturn, NotRequired, TypeAlias, TypedDict, cast

from nerfhub.cache.knobs import KNOB_EXTRA, KNOB_RANGES, VARIANT_ID, VARIANT_ID_RULE, KnobRecord
from nerfhub.cache.validate import JSONPathError, JSONRules
from nerfhub.cache.validate import at as _at
from nerfhub.cache.validate import key as _key
from nerfhub.cache.verify import BLOB_NAME
from nerfhub.errors import InputError

__all__ = [
    "BLOB_ROLES",
    "CATALOG_SCHEMA",
    "MEDIA_TYPES",
    "PSNR_CEILING_DB",
    "SCENE_NAME_RULE",
    "SCENE_TYPES",
    "BlobRef",
    "CameraRecord",
    "CatalogDocument",
    "CatalogError",
    "InvalidSceneName",
    "Reference",
    "SceneInfo",
    "Variant",
    "canonical_bytes",
    "catalog_blobs",
    "check_scene_name",
    "iter_variants",
    "validate_catalog",
]

#: The version this nerfhub writes and the newest it reads.
CATALOG_SCHEMA = 1
#: the largest ``scene.patch`` a catalog may name
MAX_PATCH = 32
SCENE_TYPES = ("synthetic", "forward")
#: The blob roles of a variant and the media type each is stored and served with
#: (docs/formats.md § Variant encoding); every variant has all four. Draco has no
#: registered media type (google/draco#761); ``application/vnd.google.draco`` is the name
#: file-type detectors use.
MEDIA_TYPES: Mapping[str, str] = MappingProxyType(
    {
        "geometry": "application/vnd.google.draco",
        "feat0": "image/png",
        "feat1": "image/png",
        "mlp": "application/json",
    }
)
BLOB_ROLES = tuple(MEDIA_TYPES)
#: PSNR of identical images (docs/formats.md § Metrics: MSE floored at 1e-10).
PSNR_CEILING_DB = 100.0
SCENE_NAME_RULE = "1-64 characters from a-z 0-9 . _ -, starting with a letter or digit"

_SCENE_NAME = re.compile(r"[a-z0-9][a-z0-9._-]{0,63}")
# RFC 6838 §4.2 restricted names, lower case so that a media type has one spelling.
_MEDIA_TYPE = re.compile(r"[a-z0-9][a-z0-9!#$&^_.+-]{0,126}/[a-z0-9][a-z0-9!#$&^_.+-]{0,126}")

JSONValue: TypeAlias = "bool | int | float | str | list[JSONValue] | dict[str, JSONValue] | None"


class BlobRef(TypedDict):
    sha256: str
    size: int
    media_type: str


class Variant(TypedDict):
    id: str
    width: int
    knobs: KnobRecord
    psnr_db: float
    psnr_gt_db: float | None
    ssim: float | None
    ssim_gt: float | None
    size_bytes: int
    blobs: dict[str, BlobRef]


class SceneInfo(TypedDict):
    """``type``, ``resolution`` and optionally ``patch`` (texels along a triangle's side of
    the atlas's patch layout, 1 when absent); the document may carry further free-form
    keys."""

    type: Literal["synthetic", "forward"]
    resolution: list[int]
    patch: NotRequired[int]


class Reference(TypedDict):
    width: int
    bits: int
    views: list[int]


class CameraRecord(TypedDict):
    """A dataset camera as the catalog lists it (the viewer's views; docs/formats.md)."""

    split: str
    index: int
    image: str
    c2w: list[list[float]]
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


class CatalogDocument(TypedDict):
    schema: int
    name: str
    scene: SceneInfo
    widths: list[int]
    reference: Reference
    baseline: Variant
    variants: dict[str, list[Variant]]
    cameras: list[CameraRecord]
    provenance: dict[str, JSONValue]


class CatalogError(JSONPathError):
    """A catalog document that does not match the schema; ``path`` is the JSON path at fault."""


_RULES = JSONRules(CatalogError, "catalog")
_show = _RULES.show
_kind = _RULES.kind


def _fail(path: str, problem: str) -> NoReturn:
    _RULES.fail(path, problem)


class InvalidSceneName(InputError):  # noqa: N818 (names what happened)
    """A scene name outside :data:`SCENE_NAME_RULE` (it becomes a file name and a URL part)."""


def check_scene_name(name: str) -> str:
    if not isinstance(name, str) or _SCENE_NAME.fullmatch(name) is None:
        raise InvalidSceneName(f"invalid scene name {_show(name)}: use {SCENE_NAME_RULE}")
    return name


def canonical_bytes(doc: Mapping[str, object]) -> bytes:
    """The one serialization of ``doc``: sorted keys, no spaces, ASCII, no NaN."""
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def iter_variants(doc: CatalogDocument) -> Iterator[Variant]:
    """The baseline, then every width's front in width order."""
    yield doc["baseline"]
    for width in doc["widths"]:
        yield from doc["variants"][str(width)]


def catalog_blobs(doc: CatalogDocument) -> set[str]:
    """Every blob sha256 the catalog references (the roots a gc must keep)."""
    return {blob["sha256"] for v in iter_variants(doc) for blob in v["blobs"].values()}


def validate_catalog(doc: Mapping[str, object]) -> CatalogDocument:
    """Check ``doc`` against schema :data:`CATALOG_SCHEMA`; return a normalized copy.

    Raises :class:`CatalogError` naming the first JSON path that is wrong. The schema
    version is checked first: a newer document may differ everywhere, and the useful
    message then is "upgrade nerfhub", not a list of unknown keys.
    """
    if not isinstance(doc, Mapping):
        _fail("", f"expected a JSON object, got {_kind(doc)}")
    schema = _schema_version(doc)
    top = _object(
        doc,
        "",
        required=(
            "schema",
            "name",
            "scene",
            "widths",
            "reference",
            "baseline",
            "variants",
            "cameras",
            "provenance",
        ),
    )
    name = _str(top["name"], "name", pattern=_SCENE_NAME, rule=SCENE_NAME_RULE)
    widths = _widths(top["widths"], "widths")
    ctx = _Context(widths)
    out: CatalogDocument = {
        "schema": schema,
        "name": name,
        "scene": _scene(top["scene"], "scene"),
        "widths": widths,
        "reference": _reference(top["reference"], "reference", widths),
        "baseline": _variant(top["baseline"], "baseline", ctx, under=None),
        "variants": _variants(top["variants"], "variants", ctx),
        "cameras": _cameras(top["cameras"], "cameras"),
        "provenance": _free_object(top["provenance"], "provenance"),
    }
    return out


# -- the parts ------------------------------------------------------------------------------


@dataclass
class _Context:
    """What cross-field checks remember while walking one document."""

    widths: list[int]
    ids: dict[str, str] = field(default_factory=dict)  # variant id -> its path
    blob_sizes: dict[str, tuple[int, str]] = field(default_factory=dict)  # sha -> (size, path)


def _schema_version(doc: Mapping[str, object]) -> int:
    if "schema" not in doc:
        _fail("schema", "required key is missing")
    version = doc["schema"]
    if isinstance(version, bool) or not isinstance(version, int):
        _fail("schema", f"expected an integer schema version, got {_show(version)}")
    if version > CATALOG_SCHEMA:
        _fail(
            "schema",
            f"catalog schema {version} is newer than this nerfhub understands "
            f"({CATALOG_SCHEMA}); upgrade nerfhub to read it",
        )
    if version < 1:
        _fail("schema", f"expected a schema version from 1 to {CATALOG_SCHEMA}, got {version}")
    return version


def _scene(value: object, path: str) -> SceneInfo:
    obj = _object(value, path, required=("type", "resolution"), extra=True)
    kind = _str(obj["type"], _key(path, "type"))
    if kind not in SCENE_TYPES:
        _fail(_key(path, "type"), f"expected one of {', '.join(SCENE_TYPES)}, got {_show(kind)}")
    res_path = _key(path, "resolution")
    res = _list(obj["resolution"], res_path)
    if len(res) != 2:
        _fail(res_path, f"expected [width, height], got {len(res)} items")
    out: dict[str, JSONValue] = {
        k: _json(v, _key(path, k))
        for k, v in obj.items()
        if k not in ("type", "resolution", "patch")
    }
    if "patch" in obj:  # texels along a triangle's side of the atlas (docs/formats.md)
        out["patch"] = _int(obj["patch"], _key(path, "patch"), lo=1, hi=MAX_PATCH)
    out["type"] = kind
    out["resolution"] = [_int(v, _at(res_path, i), lo=1) for i, v in enumerate(res)]
    return cast(SceneInfo, out)


def _widths(value: object, path: str) -> list[int]:
    items = _list(value, path)
    if not items:
        _fail(path, "expected at least one width")
    widths = [_int(v, _at(path, i), lo=1) for i, v in enumerate(items)]
    for i in range(1, len(widths)):
        if widths[i] <= widths[i - 1]:
            _fail(_at(path, i), f"widths must be strictly ascending, got {widths}")
    return widths


def _reference(value: object, path: str, widths: list[int]) -> Reference:
    obj = _object(value, path, required=("width", "bits", "views"))
    width = _member_width(obj["width"], _key(path, "width"), widths)
    bits = _int(obj["bits"], _key(path, "bits"), lo=1, hi=8)
    views_path = _key(path, "views")
    items = _list(obj["views"], views_path)
    views = [_int(v, _at(views_path, i), lo=0) for i, v in enumerate(items)]
    if len(set(views)) != len(views):
        _fail(views_path, f"view indices repeat: {views}")
    return {"width": width, "bits": bits, "views": views}


def _variants(value: object, path: str, ctx: _Context) -> dict[str, list[Variant]]:
    keys = tuple(str(w) for w in ctx.widths)
    obj = _object(value, path, required=keys)
    out: dict[str, list[Variant]] = {}
    for width, key in zip(ctx.widths, keys, strict=True):
        list_path = _key(path, key)
        items = _list(obj[key], list_path)
        if not items:
            _fail(list_path, "expected at least one variant (the width's Pareto front)")
        front = [_variant(v, _at(list_path, i), ctx, under=width) for i, v in enumerate(items)]
        for i in range(1, len(front)):
            if front[i]["size_bytes"] < front[i - 1]["size_bytes"]:
                _fail(
                    _key(_at(list_path, i), "size_bytes"),
                    f"{front[i]['size_bytes']} is smaller than {front[i - 1]['size_bytes']} "
                    f"at [{i - 1}]: each front is sorted by size_bytes ascending",
                )
        out[key] = front
    return out


def _variant(value: object, path: str, ctx: _Context, *, under: int | None) -> Variant:
    obj = _object(
        value,
        path,
        required=("id", "width", "knobs", "psnr_db", "size_bytes", "blobs"),
        optional=("psnr_gt_db", "ssim", "ssim_gt"),
    )
    id_path = _key(path, "id")
    vid = _str(obj["id"], id_path, pattern=VARIANT_ID, rule=VARIANT_ID_RULE)
    if vid in ctx.ids:
        _fail(id_path, f"duplicate variant id {vid!r} (also at {ctx.ids[vid]})")
    ctx.ids[vid] = path
    width_path = _key(path, "width")
    width = _member_width(obj["width"], width_path, ctx.widths)
    if under is not None and width != under:
        _fail(width_path, f"expected {under} (the width of the list it is in), got {width}")
    psnr = (0.0, PSNR_CEILING_DB)
    blobs_path = _key(path, "blobs")
    blobs_obj = _object(obj["blobs"], blobs_path, required=BLOB_ROLES)
    blobs = {r: _blob(blobs_obj[r], _key(blobs_path, r), ctx) for r in BLOB_ROLES}
    size_path = _key(path, "size_bytes")
    size = _int(obj["size_bytes"], size_path, lo=0)
    total = sum(b["size"] for b in blobs.values())
    if size != total:
        _fail(size_path, f"{size} is not the sum of its blob sizes ({total})")
    return {
        "id": vid,
        "width": width,
        "knobs": _knobs(obj["knobs"], _key(path, "knobs")),
        "psnr_db": _number(obj["psnr_db"], _key(path, "psnr_db"), within=psnr),
        "psnr_gt_db": _optional_number(obj, "psnr_gt_db", path, within=psnr),
        "ssim": _optional_number(obj, "ssim", path, within=(-1.0, 1.0)),
        "ssim_gt": _optional_number(obj, "ssim_gt", path, within=(-1.0, 1.0)),
        "size_bytes": size,
        "blobs": blobs,
    }


def _knobs(value: object, path: str) -> KnobRecord:
    obj = _object(value, path, required=tuple(KNOB_RANGES))
    out = {}
    for k, (lo, hi) in KNOB_RANGES.items():
        if obj[k] in KNOB_EXTRA.get(k, ()) and not isinstance(obj[k], bool):
            out[k] = obj[k]
            continue
        out[k] = _int(obj[k], _key(path, k), lo=lo, hi=hi)
    return cast(KnobRecord, out)


def _blob(value: object, path: str, ctx: _Context) -> BlobRef:
    obj = _object(value, path, required=("sha256", "size", "media_type"))
    sha = _str(
        obj["sha256"], _key(path, "sha256"), pattern=BLOB_NAME, rule="64 lowercase hex digits"
    )
    size_path = _key(path, "size")
    size = _int(obj["size"], size_path, lo=0)
    media = _str(
        obj["media_type"], _key(path, "media_type"), pattern=_MEDIA_TYPE, rule="e.g. image/png"
    )
    # Content addressing: one name, one content, so one size wherever it is referenced.
    seen = ctx.blob_sizes.setdefault(sha, (size, size_path))
    if seen[0] != size:
        _fail(size_path, f"{size} differs from {seen[0]} given for the same blob at {seen[1]}")
    return {"sha256": sha, "size": size, "media_type": media}


def _cameras(value: object, path: str) -> list[CameraRecord]:
    seen: dict[tuple[str, int], str] = {}
    out: list[CameraRecord] = []
    for i, item in enumerate(_list(value, path)):
        cam = _camera(item, _at(path, i))
        view = (cam["split"], cam["index"])
        if view in seen:
            _fail(_at(path, i), f"duplicate camera {view[0]}:{view[1]} (also at {seen[view]})")
        seen[view] = _at(path, i)
        out.append(cam)
    return out


def _camera(value: object, path: str) -> CameraRecord:
    obj = _object(
        value,
        path,
        required=("split", "index", "image", "c2w", "fx", "fy", "cx", "cy", "width", "height"),
    )
    c2w_path = _key(path, "c2w")
    rows = _list(obj["c2w"], c2w_path)
    if len(rows) != 4:
        _fail(c2w_path, f"expected a 4×4 matrix, got {len(rows)} rows")
    c2w: list[list[float]] = []
    for r, row in enumerate(rows):
        cells = _list(row, _at(c2w_path, r))
        if len(cells) != 4:
            _fail(_at(c2w_path, r), f"expected 4 numbers, got {len(cells)}")
        c2w.append([_number(x, _at(_at(c2w_path, r), c)) for c, x in enumerate(cells)])
    positive = (0.0, math.inf)
    return {
        "split": _str(obj["split"], _key(path, "split")),
        "index": _int(obj["index"], _key(path, "index"), lo=0),
        "image": _str(obj["image"], _key(path, "image")),
        "c2w": c2w,
        "fx": _number(obj["fx"], _key(path, "fx"), within=positive, open_low=True),
        "fy": _number(obj["fy"], _key(path, "fy"), within=positive, open_low=True),
        "cx": _number(obj["cx"], _key(path, "cx")),
        "cy": _number(obj["cy"], _key(path, "cy")),
        "width": _int(obj["width"], _key(path, "width"), lo=1),
        "height": _int(obj["height"], _key(path, "height"), lo=1),
    }


def _free_object(value: object, path: str) -> dict[str, JSONValue]:
    obj = _object(value, path, required=(), extra=True)
    return {k: _json(v, _key(path, k)) for k, v in obj.items()}


# -- primitives -----------------------------------------------------------------------------


def _object(
    value: object,
    path: str,
    *,
    required: Sequence[str],
    optional: Sequence[str] = (),
    extra: bool = False,
) -> Mapping[str, object]:
    if not isinstance(value, Mapping):
        _fail(path, f"expected an object, got {_kind(value)}")
    for key in value:
        if not isinstance(key, str):
            _fail(path, f"object keys must be strings, got {_show(key)}")
    for key in required:
        if key not in value:
            _fail(_key(path, key), "required key is missing")
    if not extra:
        allowed = set(required) | set(optional)
        unknown = sorted(k for k in value if k not in allowed)
        if unknown:
            # Strict objects catch typos ("psnr" for "psnr_db") that would otherwise pass.
            _fail(_key(path, unknown[0]), f"unknown key (allowed: {', '.join(sorted(allowed))})")
    return cast(Mapping[str, object], value)


def _list(value: object, path: str) -> Sequence[object]:
    if not isinstance(value, list | tuple):
        _fail(path, f"expected a list, got {_kind(value)}")
    return value


def _str(
    value: object, path: str, *, pattern: re.Pattern[str] | None = None, rule: str = ""
) -> str:
    if not isinstance(value, str) or not value:
        _fail(path, f"expected a non-empty string, got {_kind(value)}")
    if pattern is not None and pattern.fullmatch(value) is None:
        _fail(path, f"{_show(value)} does not match the rule: {rule}")
    return value


def _int(value: object, path: str, *, lo: int | None = None, hi: int | None = None) -> int:
    if lo is not None and hi is not None:
        want = f"an integer from {lo} to {hi}"
    elif lo == 0:
        want = "a non-negative integer"
    elif lo == 1:
        want = "a positive integer"
    else:
        want = "an integer"
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(path, f"expected {want}, got {_kind(value)}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        _fail(path, f"expected {want}, got {_kind(value)}")
    return value


def _number(
    value: object,
    path: str,
    *,
    within: tuple[float, float] = (-math.inf, math.inf),
    open_low: bool = False,
) -> float:
    lo, hi = within
    if open_low:
        want = f"a number greater than {lo:g}"
    elif math.isinf(lo) and math.isinf(hi):
        want = "a finite number"
    else:
        want = f"a number from {lo:g} to {hi:g}"
    if isinstance(value, bool) or not isinstance(value, int | float):
        _fail(path, f"expected {want}, got {_kind(value)}")
    number = float(value)
    too_low = number <= lo if open_low else number < lo
    if not math.isfinite(number) or too_low or number > hi:
        _fail(path, f"expected {want}, got {_kind(value)}")
    return number


def _optional_number(
    obj: Mapping[str, object], key: str, path: str, *, within: tuple[float, float]
) -> float | None:
    value = obj.get(key)
    return None if value is None else _number(value, _key(path, key), within=within)


def _member_width(value: object, path: str, widths: list[int]) -> int:
    width = _int(value, path, lo=1)
    if width not in widths:
        _fail(path, f"{width} is not one of the catalog's widths {widths}")
    return width


def _json(value: object, path: str) -> JSONValue:
    """A deep copy of a free-form JSON value, refusing anything JSON cannot carry."""
    if value is None or isinstance(value, bool | str | int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            _fail(path, f"expected a finite number, got {value!r}")
        return value
    if isinstance(value, list | tuple):
        return [_json(v, _at(path, i)) for i, v in enumerate(value)]
    if isinstance(value, Mapping):
        out: dict[str, JSONValue] = {}
        for k, v in value.items():
            if not isinstance(k, str):
                _fail(path, f"object keys must be strings, got {_show(k)}")
            out[k] = _json(v, _key(path, k))
        return out
    _fail(path, f"expected a JSON value, got {_kind(value)}")
