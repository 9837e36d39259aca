"""Profiling a small trained scene end to end: quality evaluation, NSGA-II vs the exact front,
the memo (resume), the stored catalog and the CLI (paper §3.3, issue 4)."""

from __future__ import annotations

import itertools
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.knobs import Knobs, knob_values
from nerfhub.cache.schema import catalog_blobs
from nerfhub.cache.store import BlobStore
from nerfhub.cli import main
from nerfhub.errors import InputError
from nerfhub.offline.encode.encoders import decode_geometry, decode_mlp, decode_png, texture_key
from nerfhub.offline.profile.memo import Memo, VariantCosts
from nerfhub.offline.profile.parallel import one_blas_thread
from nerfhub.offline.profile.pareto import dominated_pairs
from nerfhub.offline.profile.profiler import ProfileConfig, profile_scene
from nerfhub.offline.profile.quality import QualityEvaluator, reference_images, sample_views
from nerfhub.offline.profile.search import (
    KNOB_ORDER,
    KNOB_VALUES,
    SearchConfig,
    exchange_rows,
    initial_rows,
    knobs_row,
    row_knobs,
    warm_start_rows,
)
from nerfhub.offline.publish.build import profile_stored, scene_work
from nerfhub.offline.render.reference import SceneRenderer
from nerfhub.offline.scene.representation import Representation
from tests.offline.training_fixtures import copy_of_small_training

pytestmark = pytest.mark.slow

#: small enough for CI, large enough that the search has something to find
SMALL = ProfileConfig(search=SearchConfig(), views=3, workers=1)  # the paper's NSGA-II


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("store")
    copy_of_small_training(tmp_path_factory, scene_work(root, "small") / "train")
    return root


@pytest.fixture(scope="module")
def model(store: Path) -> Representation:
    return Representation.load(scene_work(store, "small") / "train" / "model")


@pytest.fixture(scope="module")
def published(store: Path) -> dict:
    return profile_stored(store, "small", replace(SMALL, exact=True), log=lambda _: None)


def test_quality_evaluator_renders_what_the_reference_renderer_renders(
    model: Representation, tmp_path: Path
) -> None:
    cams = [f.camera for f in model.frames_of("train")][:2]
    refs = reference_images(model, cams)
    ev = QualityEvaluator(model, cams, refs, gbuffer_dir=tmp_path)
    for width, bits in ((model.widths[0], 3), (model.widths[-1], 8)):
        want = SceneRenderer.for_variant(model, width=width, bits=bits).render(cams[0]).rgb
        np.testing.assert_array_equal(ev.images(width, bits, None)[0], want)
    # the reference itself scores the documented PSNR ceiling
    assert ev.score(model.widths[-1], 8, None).psnr_db == 100.0
    # pass 1 is rasterized once per mesh and shared through the disk cache
    assert ev.rasterizations == 1
    again = QualityEvaluator(model, cams, refs, gbuffer_dir=tmp_path)
    np.testing.assert_array_equal(
        again.images(model.widths[0], 3, None)[0], ev.images(model.widths[0], 3, None)[0]
    )
    assert again.rasterizations == 0


def test_lossy_geometry_lowers_quality(model: Representation) -> None:
    cams = [f.camera for f in model.frames_of("train")][:2]
    ev = QualityEvaluator(model, cams, reference_images(model, cams))
    w = model.widths[-1]
    fine, coarse = ev.score(w, 8, (14, 14)), ev.score(w, 8, (6, 10))
    assert fine.psnr_db > coarse.psnr_db


def test_sample_views_is_seeded_and_distinct(model: Representation) -> None:
    cams = [f.camera for f in model.frames_of("train")]
    a = sample_views(cams, 5, seed=1)
    assert a == sample_views(cams, 5, seed=1)
    assert len(set(a)) == 5
    assert a == sorted(a)
    assert sample_views(cams, 100) == list(range(len(cams)))


def test_nsga2_reaches_the_exact_hypervolume(published: dict) -> None:
    base = published["baseline"]["size_bytes"]
    compared = 0
    for w, r in published["widths"].items():
        assert 1 <= r["variants"] <= 60
        assert r["generations"] <= SMALL.search.max_generations
        assert r["hypervolume"] <= r["exact_hypervolume"] * (1 + 1e-9), w
        # The reference point is the baseline's size (paper §3.3.2). On this toy scene the
        # MLP is a large share of every variant, so for the wide MLPs the whole front lies
        # within a few hundred bytes of the baseline and the hypervolume measures PNG-level
        # byte noise; compare where the exact front spans a real size range below it.
        smallest = min(p["size_bytes"] for p in r["exact_front"]) if r["exact_front"] else base
        if smallest <= 0.8 * base:
            # issue 4: >= 0.95. NSGA-II alone reached 0.908 at w48 on this model (its smallest
            # variant 45.5 kB where the exact front's is 42.7 kB); with ``polish`` 0.997
            assert r["hypervolume_ratio"] >= 0.95, (w, r["hypervolume_ratio"])
            compared += 1
    assert compared >= 1


def test_catalog_lists_only_pareto_variants_with_their_blobs(store: Path, published: dict) -> None:
    entry = Catalogs(BlobStore(store)).get("small")
    assert entry.sha256 == published["catalog"]["sha256"]
    doc = entry.document
    blobs = BlobStore(store)
    for sha in catalog_blobs(doc):
        blobs.verify(sha)
    for w, variants in doc["variants"].items():
        pts = np.array([[v["size_bytes"], v["psnr_db"]] for v in variants], np.float64)
        assert dominated_pairs(pts) == [], w
        assert [v["size_bytes"] for v in variants] == sorted(v["size_bytes"] for v in variants)
        for v in variants:
            assert v["size_bytes"] == sum(b["size"] for b in v["blobs"].values())
            assert v["ssim"] is not None, v["id"]  # the search skips SSIM, the kept get it
    assert doc["baseline"]["id"] == "baseline"
    assert doc["baseline"]["ssim"] is not None
    assert doc["baseline"]["knobs"]["bd"] == 8
    # the blobs decode to the variant's parts
    v = doc["variants"][str(doc["widths"][0])][0]
    k = Knobs.from_dict(v["width"], v["knobs"])
    assert decode_mlp(blobs.read(v["blobs"]["mlp"]["sha256"])).width == k.width
    feat0 = decode_png(blobs.read(v["blobs"]["feat0"]["sha256"]))
    model = Representation.load(scene_work(store, "small") / "train" / "model")
    assert feat0.shape == model.atlas.feat0.shape
    # qt 0 geometry (implicit texel addressing) needs the atlas size
    size = (feat0.shape[1], feat0.shape[0])
    mesh = decode_geometry(blobs.read(v["blobs"]["geometry"]["sha256"]), size)
    assert mesh.n_faces == model.mesh.n_faces
    assert len(doc["cameras"]) == len(model.frames)


def test_report_has_the_issue_fields(store: Path, published: dict) -> None:
    for r in published["widths"].values():
        assert {
            "hypervolume",
            "exact_hypervolume",
            "variants",
            "evaluations",
            "generations",
            "seconds",
        } <= set(r)
    assert {"psnr_db", "size_bytes"} <= set(published["baseline"])
    s = published["smallest_at_baseline_quality"]
    assert s is None or {"variant", "width", "size_bytes"} <= set(s)
    prof = scene_work(store, "small") / "profile"
    assert (
        json.loads((prof / "report.json").read_text())["widths"].keys()
        == published["widths"].keys()
    )
    for name in ("fronts.png", "indicators.png"):
        assert (prof / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_interrupted_profile_resumes_from_its_memo(store: Path, tmp_path: Path) -> None:
    work = scene_work(store, "small") / "train"
    # three profiles of the scene: a small population (the search itself is tested above)
    cfg = replace(SMALL, search=replace(SMALL.search, max_generations=4, pop_size=20, seed=7))
    calls = 0

    def interrupt(what: str, done: int, total: int) -> None:
        nonlocal calls
        calls += 1
        if calls == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        profile_scene(
            work / "model", work / "baseline", tmp_path, cfg, progress=interrupt, log=lambda _: None
        )
    resumed = profile_scene(work / "model", work / "baseline", tmp_path, cfg, log=lambda _: None)
    straight = profile_scene(
        work / "model", work / "baseline", tmp_path / "fresh", cfg, log=lambda _: None
    )
    for w in straight.widths:
        a, b = resumed.widths[w], straight.widths[w]
        assert [p.to_json() for p in a.evaluated] == [p.to_json() for p in b.evaluated]
        assert a.front == b.front


def test_cli_profile_of_an_unknown_scene_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["profile", "--store", str(tmp_path), "--name", "nope"]) == 2
    assert "no trained model" in capsys.readouterr().err


def test_cli_rejects_a_bad_scene_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["profile", "--store", str(tmp_path), "--name", "../up"]) == 2
    assert "name" in capsys.readouterr().err


def _scored_costs(model: Representation, memo: Path) -> tuple[VariantCosts, QualityEvaluator]:
    """Sizes and qualities of ``model``'s variants on two training views, memoized in ``memo``."""
    cams = [f.camera for f in model.frames_of("train")][:2]
    ev = QualityEvaluator(model, cams, reference_images(model, cams))
    return VariantCosts(model, Memo(memo), ev), ev


def test_ssim_is_scored_only_when_asked_for_and_then_kept(
    model: Representation, tmp_path: Path
) -> None:
    costs, ev = _scored_costs(model, tmp_path / "memo")
    w = model.widths[0]
    full = ev.score(w, 3, (10, 12))
    fast = costs.quality(w, 3, 10, 12)
    assert fast.ssim is None
    assert fast.psnr_db == full.psnr_db
    assert costs.quality(w, 3, 10, 12, with_ssim=True) == full
    assert costs.quality(w, 3, 10, 12) == full  # the full entry replaced the PSNR-only one
    assert costs.quality_computed == 2


def test_stored_variant_renders_what_profiling_measured(store: Path, published: dict) -> None:
    from nerfhub.offline.publish.stored import load_variant

    doc = Catalogs(BlobStore(store)).get("small").document
    v = doc["variants"][str(doc["widths"][-1])][0]
    rep, record = load_variant(store, "small", v["id"])
    assert record["id"] == v["id"]
    model = Representation.load(scene_work(store, "small") / "train" / "model")
    cams = [f.camera for f in model.frames_of("train")][:2]
    ev = QualityEvaluator(model, cams, reference_images(model, cams))
    k = Knobs.from_dict(v["width"], v["knobs"])
    want = ev.images(k.width, k.bd, (k.qp, k.qt))
    got = SceneRenderer.for_variant(rep, width=k.width, bits=k.bd)
    for cam, img in zip(cams, want, strict=True):
        np.testing.assert_allclose(got.render(cam).rgb, img, atol=1e-5)


def test_cli_renders_a_stored_variant(store: Path, published: dict, tmp_path: Path) -> None:
    out = tmp_path / "renders"
    code = main(
        [
            "render",
            "--store",
            str(store),
            "--name",
            "small",
            "--variant",
            "baseline",
            "--split",
            "train",
            "--every",
            "5",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    manifest = json.loads((out / "render.json").read_text())
    assert manifest["representation"].endswith(":small:baseline")
    assert len(list(out.rglob("*.png"))) == len(manifest["views"])


def test_cli_render_of_an_unknown_variant_exits_2(
    store: Path, published: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [
            "render",
            "--store",
            str(store),
            "--name",
            "small",
            "--variant",
            "w1-nope",
            "--out",
            str(tmp_path / "r"),
        ]
    )
    assert code == 2
    assert "no variant" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_prefetched_texture_sizes_are_the_one_by_one_ones(
    model: Representation, tmp_path: Path
) -> None:
    from nerfhub.offline.profile.search import KNOB_ORDER, KNOB_VALUES, row_knobs

    rng = np.random.default_rng(5)
    rows = np.stack([rng.integers(0, len(KNOB_VALUES[k]), 12) for k in KNOB_ORDER], axis=1)
    knobs = [row_knobs(16, r) for r in rows]
    fast = VariantCosts(model, Memo(tmp_path / "a"))
    slow = VariantCosts(model, Memo(tmp_path / "b"))
    implicit = [k for k in knobs if k.implicit and fast.allows(k)][:2]
    knobs = [k for k in knobs if not k.implicit] + implicit
    assert fast.prefetch_textures(knobs + knobs[:3]) == len({texture_key(k) for k in knobs})
    assert fast.prefetch_textures(knobs) == 0  # all in the memo now
    for k in knobs:
        args = texture_key(k)
        assert fast.texture_bytes(*args) == slow.texture_bytes(*args)


def test_prefetched_geometry_sizes_are_the_one_by_one_ones(
    model: Representation, tmp_path: Path
) -> None:
    knobs = [Knobs(16, 8, 0, 0, 9, qp, 12, cl) for qp, cl in ((8, 0), (11, 6), (14, 3))]
    fast = VariantCosts(model, Memo(tmp_path / "a"))
    slow = VariantCosts(model, Memo(tmp_path / "b"))
    assert fast.prefetch(knobs + knobs[:1]) == 3 + 1  # three geometries, one texture
    assert fast.prefetch(knobs) == 0
    for k in knobs:
        assert fast.size(k) == slow.size(k)


def test_prepared_gbuffers_are_the_one_by_one_ones(model: Representation, tmp_path: Path) -> None:
    cams = [f.camera for f in model.frames_of("train")][:2]
    refs = reference_images(model, cams)
    ev = QualityEvaluator(model, cams, refs, gbuffer_dir=tmp_path / "gb")
    geoms = [(9, 11), (12, 12), (14, 10)]
    assert ev.prepare([*geoms, (9, 11)]) == 3
    assert ev.rasterizations == 3
    assert ev.prepare(geoms) == 0  # held, and on disk
    one = QualityEvaluator(model, cams, refs)
    for g in geoms:
        for a, b in zip(ev.images(16, 4, g), one.images(16, 4, g), strict=True):
            np.testing.assert_array_equal(a, b)
    assert ev.rasterizations == 3


def test_scores_two_views_at_a_time_are_the_one_by_one_ones(model: Representation) -> None:
    cams = [f.camera for f in model.frames_of("train")][:3]
    refs = reference_images(model, cams)
    gt = [r * 0.9 + 0.05 for r in refs]  # any images of the right size
    serial = QualityEvaluator(model, cams, refs, gt, threads=1)
    threaded = QualityEvaluator(model, cams, refs, gt, threads=2)
    with one_blas_thread():
        for width, bits, geometry in [(16, 4, (12, 12)), (model.widths[-1], 8, None)]:
            a = serial.score(width, bits, geometry)
            assert a == threaded.score(width, bits, geometry)
            assert None not in (a.ssim, a.psnr_gt_db, a.ssim_gt)
            quick = threaded.score(width, bits, geometry, with_ssim=False)
            assert (quick.psnr_db, quick.psnr_gt_db, quick.ssim, quick.ssim_gt) == (
                a.psnr_db,
                a.psnr_gt_db,
                None,
                None,
            )
            for x, y in zip(
                serial.images(width, bits, geometry),
                threaded.images(width, bits, geometry),
                strict=True,
            ):
                np.testing.assert_array_equal(x, y)


def test_published_parts_encoded_in_threads_are_the_one_by_one_ones(
    model: Representation, tmp_path: Path
) -> None:
    from nerfhub.offline.publish.publisher import _PartWriter

    coders = VariantCosts(model, Memo(tmp_path / "m")).implicit_coders
    level = 3 if 1 in coders else 0
    knobs = [
        # implicit texels: the atlas follows Draco's order of these very geometry bytes
        Knobs(16, 4, 5, 1, 6, 11, 0, level),
        Knobs(16, 4, 5, 1, 6, 12, 0, level),  # the same texture knobs, another geometry
        Knobs(32, 6, 10, 0, 9, 12, 13, 1),
        Knobs(32, 6, 10, 0, 9, 12, 13, 1),
    ]
    threaded = _PartWriter(model, BlobStore(tmp_path / "a"))
    assert threaded.parts_to_encode(knobs) == 3 + 3  # geometries, texture pairs
    threaded.prepare(knobs, threads=2)
    assert threaded.parts_to_encode(knobs) == 0
    one = _PartWriter(model, BlobStore(tmp_path / "b"))
    for k in knobs:
        assert threaded.blobs(k) == one.blobs(k)


def test_polish_recombines_the_encoded_parts_and_tries_every_filter(
    model: Representation, tmp_path: Path
) -> None:
    from nerfhub.offline.profile.search import KNOB_VALUES, Evaluated, polish

    costs, _ = _scored_costs(model, tmp_path / "m")
    w = model.widths[0]
    seen = Evaluated()
    # key A (BD 2, QP 9, QT 11) seen only with an uncompressed texture; key B with zlib 9
    a = Knobs(w, 2, 0, 0, 0, 9, 11, 0)
    b = Knobs(w, 2, 5, 1, 9, 12, 12, 6)
    for k in (a, b):
        seen.add(k, costs.size(k), costs.quality(w, k.bd, k.qp, k.qt))
    before, n = costs.quality_computed, len(seen)
    assert polish(w, costs, seen, slack=0.9) >= 1
    assert costs.quality_computed == before  # no rendering: the keys' qualities are known
    for k, size, score in zip(seen.knobs[n:], seen.sizes[n:], seen.scores[n:], strict=True):
        old = 0 if (k.bd, k.qp, k.qt) == (2, 9, 11) else 1
        assert (k.bd, k.qp, k.qt) == (seen.knobs[old].bd, seen.knobs[old].qp, seen.knobs[old].qt)
        assert score == seen.scores[old]
        assert size == costs.size(k)
        assert size < seen.sizes[old]
    new_a = min(
        (i for i in range(n, len(seen)) if seen.knobs[i].qp == 9), key=lambda i: seen.sizes[i]
    )
    k = seen.knobs[new_a]
    assert (k.cs, k.png_cl, k.draco_cl) == (1, 9, 0)  # B's texture settings, A's own level
    for v in KNOB_VALUES["cf"]:  # every PNG filter was tried
        assert costs.size(replace(k, cf=v)) >= seen.sizes[new_a], v
    assert polish(w, costs, seen, slack=0.9) == 0  # nothing left to gain


def test_each_width_starts_from_the_front_of_the_width_before_it(
    store: Path, tmp_path: Path
) -> None:
    work = scene_work(store, "small") / "train"
    search = replace(SMALL.search, max_generations=2, pop_size=20, seed=5)
    assert search.warm_start  # the default
    prof = profile_scene(
        work / "model",
        work / "baseline",
        tmp_path / "warm",
        replace(SMALL, search=search),
        log=lambda _: None,
    )
    widths = sorted(prof.widths, reverse=True)  # widest first
    for before, after in itertools.pairwise(widths):
        wp = prof.widths[before]
        prev = wp.evaluated[: len(wp.evaluated) - wp.exchanged]  # its search's own, in order
        start = warm_start_rows(
            [p.knobs for p in prev], [p.size_bytes for p in prev], [p.score.psnr_db for p in prev]
        )
        assert start
        first = {tuple(knobs_row(p.knobs)) for p in prof.widths[after].evaluated[: search.pop_size]}
        assert {tuple(r) for r in start[: search.pop_size]} <= first, (before, after)
        # the start is the previous search's non-dominated configurations: its stored
        # variants among them, those the exchange did not add
        front = {tuple(knobs_row(p.knobs)) for p in wp.variants} & {
            tuple(knobs_row(p.knobs)) for p in prev
        }
        assert front <= {tuple(r) for r in start}
    # after the searches every width has tried every quality key on another width's front
    for w in widths:
        tried = {(p.knobs.bd, p.knobs.qp, p.knobs.qt) for p in prof.widths[w].evaluated}
        for v in widths:
            on_front = {(p.knobs.bd, p.knobs.qp, p.knobs.qt) for p in prof.widths[v].variants}
            assert on_front <= tried, (w, v)
    assert sum(prof.widths[w].exchanged for w in widths) > 0
    for w in widths:  # every stored variant has its SSIM, exchanged ones too
        assert all(p.score.ssim is not None for p in prof.widths[w].variants)
    # the widest width starts from random rows: the same as an independent search's
    cold = profile_scene(
        work / "model",
        work / "baseline",
        tmp_path / "cold",
        replace(SMALL, search=replace(search, warm_start=False)),
        log=lambda _: None,
    )
    w = widths[0]
    n = len(prof.widths[w].evaluated) - prof.widths[w].exchanged  # the search's own
    assert [p.to_json() for p in cold.widths[w].evaluated][:n] == [
        p.to_json() for p in prof.widths[w].evaluated
    ][:n]
    assert any(
        [p.to_json() for p in cold.widths[x].evaluated]
        != [p.to_json() for p in prof.widths[x].evaluated]
        for x in widths[1:]
    )


def test_a_warm_start_population_keeps_its_rows_and_fills_up_with_seeded_random_ones() -> None:
    cfg = SearchConfig(pop_size=12, seed=4)
    start = [[0, 1, 2, 3, 4, 0, 6], [1, 1, 1, 1, 1, 1, 1], [0, 1, 2, 3, 4, 0, 6]]
    rows = initial_rows(start, cfg)
    assert rows.dtype == np.int64
    assert rows.shape[1] == len(KNOB_ORDER)
    assert len(np.unique(rows, axis=0)) == len(rows) >= 10  # duplicates dropped
    assert {tuple(r) for r in start} <= {tuple(r) for r in rows}
    np.testing.assert_array_equal(rows, initial_rows(start, cfg))  # seeded
    assert not np.array_equal(rows, initial_rows(start, replace(cfg, seed=5)))
    hi = np.array([len(KNOB_VALUES[k]) for k in KNOB_ORDER])
    assert np.all(rows >= 0)
    assert np.all(rows < hi)
    many = [[i % 2, 0, 0, 0, i % 9, 0, 0] for i in range(40)]  # 18 distinct rows
    assert len(initial_rows(many, cfg)) == cfg.pop_size  # the first 12 distinct ones
    with pytest.raises(InputError, match="warm-start row"):
        initial_rows([[0, 0, 0, 0, 99, 0, 0]], cfg)
    # the knobs of a row are the row's
    k = row_knobs(48, np.array(start[0]))
    assert knobs_row(k) == start[0]


def test_cli_cold_widths_turns_the_warm_start_off() -> None:
    from nerfhub.cli import build_parser
    from nerfhub.cli.options import profile_config as _profile_config

    for argv, warm in (([], True), (["--cold-widths"], False)):
        args = build_parser().parse_args(["profile", "--store", "s", "--name", "n", *argv])
        assert _profile_config(args, seed=0).search.warm_start is warm


def test_exchange_offers_each_width_the_other_fronts_untried_quality_keys() -> None:
    def k(w: int, bd: int, cf: int, qp: int) -> Knobs:
        return Knobs(w, bd, cf, 2, 8, qp, 0, 6)

    widths = {
        16: (
            [k(16, 4, 5, 10), k(16, 3, 5, 9), k(16, 5, 5, 8)],
            [100, 80, 200],
            [30.0, 28.0, 20.0],  # the third is dominated
        ),
        32: ([k(32, 4, 8, 11), k(32, 4, 1, 10)], [120, 150], [32.0, 31.0]),
    }
    rows = exchange_rows(widths)
    # w32 tried (4, 10, 0) already; of w16's front only (3, 9, 0) is new to it
    assert rows[32] == [knobs_row(k(16, 3, 5, 9))]
    # w32's front is (4, 11, 0) alone ((4, 10, 0) at 150 B is dominated there)
    assert rows[16] == [knobs_row(k(32, 4, 8, 11))]
    assert row_knobs(32, np.array(rows[32][0])) == k(32, 3, 5, 9)
    assert exchange_rows({16: widths[16]}) == {16: []}


def test_draco_levels_sharing_a_memo_entry_write_the_same_bytes(model: Representation) -> None:
    from nerfhub.offline.encode.encoders import encode_geometry, same_bytes_level

    shared = 0
    for qp in (6, 10, 14):
        for qt in knob_values("qt"):
            for level in knob_values("draco_cl"):
                same = same_bytes_level(qt, level)
                assert same <= level
                if same != level:
                    shared += 1
                    assert encode_geometry(model.mesh, qp, qt, level) == encode_geometry(
                        model.mesh, qp, qt, same
                    ), (qp, qt, level, same)
    assert shared == 3 * (len(knob_values("qt")) + 1)  # level 2 everywhere, 5 at QT 0
    # and the levels it keeps apart are apart on this mesh (the edgebreaker coders)
    assert encode_geometry(model.mesh, 10, 0, 6) != encode_geometry(model.mesh, 10, 0, 5)
