"""Memoized variant evaluation: each part of a variant is computed once per knob tuple that
actually changes it, and kept on disk so that an interrupted profile resumes (paper §3.3).

- texture bytes depend on ``(BD, CF, CS, PNG-CL)`` (the atlas is the same for every width);
- geometry bytes on ``(QP, QT, Draco-CL)``;
- MLP bytes on ``(width, BD ≤ D ? BD : 8)`` (the fine-tuned copy, else the sliced master);
- quality on ``(width, BD, QP, QT)`` only: PNG is lossless and Draco's level does not change
  the decoded mesh (``tests/offline/encode/test_encoders.py`` proves both); its SSIMs only
  once asked for (the variants a profile keeps), the PSNRs the search ranks by for every
  configuration.

The memo is a diskcache ``Cache`` (SQLite, safe across the parallel width workers), keyed
by strings; its folder is named after the representation's fingerprint, so a retrained
model never reads stale figures.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

from nerfhub.cache.knobs import Knobs
from nerfhub.errors import InputError
from nerfhub.offline.encode.encoders import (
    at_bits,
    encode_feature_png,
    encode_geometry,
    encode_mlp,
    layout_atlas,
    same_bytes_level,
    texture_key,
    variant_mlp,
)
from nerfhub.offline.encode.layout import coder, face_slots, implicit_coders
from nerfhub.offline.profile.quality import QualityEvaluator, QualityScore
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.representation import Representation

T = TypeVar("T")

#: bump when what a memo entry means changes (encoder settings, quality definition)
MEMO_VERSION = 2  # 2: texture sizes per atlas layout (qt 0, offline/encode/layout.py)


def representation_fingerprint(folder: Path | str) -> str:
    """sha256 over a representation folder's files (names and bytes), 16 hex digits."""
    h = hashlib.sha256()
    for path in sorted(Path(folder).iterdir()):
        if path.is_file():
            h.update(path.name.encode())
            h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()[:16]


class Memo:
    """A persistent ``key → value`` map (diskcache; values are small ints and dicts)."""

    def __init__(self, folder: Path | str) -> None:
        import diskcache

        self.folder = Path(folder)
        self._cache = diskcache.Cache(
            str(self.folder), size_limit=2**34, eviction_policy="none", timeout=60
        )
        self.hits = 0
        self.misses = 0

    def get_or(self, key: str, compute: Callable[[], T]) -> T:
        value = self._cache.get(key, default=None, retry=True)
        if value is not None:
            self.hits += 1
            return value
        self.misses += 1
        value = compute()
        self._cache.set(key, value, retry=True)
        return value

    def get(self, key: str) -> Any:
        """The value under ``key``, or None."""
        value = self._cache.get(key, default=None, retry=True)
        if value is not None:
            self.hits += 1
        return value

    def has(self, key: str) -> bool:
        return self._cache.get(key, default=None, retry=True) is not None

    def put(self, key: str, value: object) -> None:
        self.misses += 1
        self._cache.set(key, value, retry=True)

    def close(self) -> None:
        self._cache.close()


class VariantCosts:
    """Size and quality of variants of one representation, each part memoized.

    ``prefix`` keeps the entries of different models (the model, the baseline) apart in
    one memo.
    """

    def __init__(
        self,
        rep: Representation,
        memo: Memo,
        quality: QualityEvaluator | None = None,
        *,
        prefix: str = "model",
    ) -> None:
        self.rep = rep
        self.memo = memo
        self.quality_evaluator = quality
        self.prefix = f"v{MEMO_VERSION}/{prefix}"
        self._mlp: dict[tuple[int, int], int] = {}
        self.quality_computed = 0
        self._implicit: tuple[int, ...] | None = None
        self._atlases: dict[tuple[int, int], FeatureAtlas] = {}
        #: the sizes this process has read or written, by memo key: a size never changes
        #: for its key, and the exact front alone reads a great many of them (each a
        #: diskcache read otherwise)
        self._sizes: dict[str, int] = {}

    @property
    def implicit_coders(self) -> tuple[int, ...]:
        """The Draco coders ``qt`` 0 can use with this atlas (``layout.implicit_coders``;
        none when its UVs are not a patch layout)."""
        if self._implicit is None:
            try:
                face_slots(
                    self.rep.mesh, self.rep.atlas.width, self.rep.atlas.height, self.rep.patch
                )
                self._implicit = implicit_coders(self.rep.patch)
            except InputError:
                self._implicit = ()
        return self._implicit

    @property
    def implicit_supported(self) -> bool:
        """Whether some variant can use implicit texel addressing (``qt`` 0)."""
        return bool(self.implicit_coders)

    def allows(self, knobs: Knobs) -> bool:
        """Whether ``knobs`` can be encoded: ``qt`` 0 only with a coder of
        ``implicit_coders``."""
        return not knobs.implicit or coder(knobs.draco_cl) in self.implicit_coders

    @property
    def atlas_layouts(self) -> tuple[int, ...]:
        """The atlas orders variants use: -1 (explicit UVs), then each implicit coder's."""
        return (-1, *self.implicit_coders)

    def _texture_key(self, bd: int, cf: int, cs: int, level: int, layout: int) -> str:
        return f"{self.prefix}/tex/{bd}/{cf}/{cs}/{level}/{layout}"

    def _atlas(self, layout: int, bd: int) -> FeatureAtlas:
        """The atlas in ``layout``'s order truncated to ``bd`` bits, built once per process
        (hashing the mesh to find Draco's order and truncating cost as much as a PNG)."""
        key = (layout, bd)
        if key not in self._atlases:
            self._atlases[key] = at_bits(layout_atlas(self.rep, layout), bd)
        return self._atlases[key]

    def _encode_textures(self, bd: int, cf: int, cs: int, level: int, layout: int) -> int:
        a = self._atlas(layout, bd)
        return len(encode_feature_png(a.feat0, cf, cs, level)) + len(
            encode_feature_png(a.feat1, cf, cs, level)
        )

    def texture_bytes(self, bd: int, cf: int, cs: int, level: int, layout: int = -1) -> int:
        """feat0 + feat1 bytes; ``layout`` -1: the trained atlas order, 0/1: Draco's
        sequential / edgebreaker order (implicit texel addressing, ``atlas_layout``)."""
        return self._size(
            self._texture_key(bd, cf, cs, level, layout),
            lambda: self._encode_textures(bd, cf, cs, level, layout),
        )

    def _size(self, key: str, compute: Callable[[], int]) -> int:
        size = self._sizes.get(key)
        if size is None:
            size = self._sizes[key] = self.memo.get_or(key, compute)
        return size

    def _has_size(self, key: str) -> bool:
        if key in self._sizes:
            return True
        size = self.memo.get(key)
        if size is None:
            return False
        self._sizes[key] = size
        return True

    def prefetch_textures(self, knobs: Sequence[Knobs], threads: int = 2) -> int:
        """Encode the textures of ``knobs`` the memo does not hold yet, ``threads`` at a
        time (libpng and zlib run without the GIL, so no core idles while another
        encodes); returns how many were encoded.
        The sizes are the ones ``texture_bytes`` would compute, one by one."""
        return self.prefetch_texture_keys([texture_key(k) for k in knobs], threads)

    def prefetch_texture_keys(
        self, keys: Sequence[tuple[int, int, int, int, int]], threads: int = 2
    ) -> int:
        """``prefetch_textures`` for ``(BD, CF, CS, PNG-CL, layout)`` tuples."""
        return self._prefetch(self._texture_todo(keys), threads)

    def prefetch(self, knobs: Sequence[Knobs], threads: int = 2) -> int:
        """Encode the textures and geometries of ``knobs`` the memo lacks, ``threads`` at a
        time in one pool; returns how many encodes ran. Draco releases the GIL as libpng
        does, and geometry encodes are a large part of a cold search."""
        todo = self._texture_todo([texture_key(k) for k in knobs])
        for k in knobs:
            key = self._geometry_key(k.qp, k.qt, k.draco_cl)
            if key not in todo and not self._has_size(key):
                todo[key] = ("geo", k.qp, k.qt, k.draco_cl)
        return self._prefetch(todo, threads)

    def _texture_todo(
        self, keys: Sequence[tuple[int, int, int, int, int]]
    ) -> dict[str, tuple[Any, ...]]:
        todo: dict[str, tuple[Any, ...]] = {}
        for args in keys:
            key = self._texture_key(*args)
            if key not in todo and not self._has_size(key):
                todo[key] = ("tex", *args)
        return todo

    def _encode(self, job: tuple[Any, ...]) -> int:
        if job[0] == "tex":
            return self._encode_textures(*job[1:])
        return len(encode_geometry(self.rep.mesh, *job[1:]))

    def _prefetch(self, todo: dict[str, tuple[Any, ...]], threads: int) -> int:
        if not todo:
            return 0
        for job in todo.values():
            if job[0] == "tex":
                self._atlas(job[5], job[1])  # built here, not raced for in the threads
        if threads <= 1 or len(todo) == 1:
            sizes = [self._encode(job) for job in todo.values()]
        else:
            with ThreadPoolExecutor(max_workers=threads) as pool:
                sizes = list(pool.map(self._encode, todo.values()))
        for key, size in zip(todo, sizes, strict=True):
            self.memo.put(key, size)
            self._sizes[key] = size
        return len(todo)

    def _geometry_key(self, qp: int, qt: int, level: int) -> str:
        # levels that write the same bytes share one entry (``same_bytes_level``)
        return f"{self.prefix}/geo/{qp}/{qt}/{same_bytes_level(qt, level)}"

    def geometry_bytes(self, qp: int, qt: int, level: int) -> int:
        return self._size(
            self._geometry_key(qp, qt, level),
            lambda: len(encode_geometry(self.rep.mesh, qp, qt, level)),
        )

    def mlp_bytes(self, width: int, bd: int) -> int:
        key = (width, bd)
        if key not in self._mlp:
            weights, tuned = variant_mlp(self.rep, width, bd)
            self._mlp[key] = len(encode_mlp(weights, width=width, bits=bd, finetuned=tuned))
        return self._mlp[key]

    def size(self, k: Knobs) -> int:
        """Total bytes a client downloads for the variant (texture + geometry + MLP)."""
        return (
            self.texture_bytes(*texture_key(k))
            + self.geometry_bytes(k.qp, k.qt, k.draco_cl)
            + self.mlp_bytes(k.width, k.bd)
        )

    def _quality_key(self, width: int, bd: int, qp: int, qt: int) -> str:
        return f"{self.prefix}/q/{width}/{bd}/{qp}/{qt}"

    def prepare_quality(self, width: int, knobs: Sequence[Knobs], threads: int = 2) -> int:
        """Pass 1 of the meshes whose quality scores among ``knobs`` the memo lacks, their
        meshes decoded ``threads`` at a time (``QualityEvaluator.prepare``)."""
        if self.quality_evaluator is None:
            return 0
        need = [
            (k.qp, k.qt)
            for k in knobs
            if not self.memo.has(self._quality_key(width, k.bd, k.qp, k.qt))
        ]
        return self.quality_evaluator.prepare(list(dict.fromkeys(need)), threads)

    def quality(
        self, width: int, bd: int, qp: int, qt: int, *, with_ssim: bool = False
    ) -> QualityScore:
        """The variant's quality; only ``(width, BD, QP, QT)`` matter (module docstring).

        Without ``with_ssim`` the SSIMs may be None (an entry computed for the search);
        with it an entry that lacks them is scored again in full and replaced."""
        key = self._quality_key(width, bd, qp, qt)
        value = self.memo.get(key)
        if value is None or (with_ssim and value.get("ssim") is None):
            if self.quality_evaluator is None:
                raise RuntimeError("this VariantCosts has no quality evaluator")
            self.quality_computed += 1
            score = self.quality_evaluator.score(width, bd, (qp, qt), with_ssim=with_ssim)
            value = score.to_json()
            self.memo.put(key, value)
        return QualityScore.from_json(value)


def memo_folder(profile_dir: Path, model_fp: str, views: list[int]) -> Path:
    """Where a model's memo lives: one folder per (representation, view sample)."""
    tag = hashlib.sha256(json.dumps([model_fp, views, MEMO_VERSION]).encode()).hexdigest()[:12]
    return profile_dir / f"memo-{tag}"
