"""The catalog schema: what validates, what is refused (and where), canonical bytes."""

from __future__ import annotations

import copy
import json
import random
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nerfhub.cache.knobs import Knobs
from nerfhub.cache.schema import (
    CATALOG_SCHEMA,
    CatalogError,
    InvalidSceneName,
    canonical_bytes,
    catalog_blobs,
    check_scene_name,
    iter_variants,
    validate_catalog,
)
from nerfhub.cache.store import BlobStore
from nerfhub.errors import InputError
from tests.cache.factories import knobs, make_catalog

Doc = dict[str, Any]


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Doc:
    return make_catalog(BlobStore(tmp_path_factory.mktemp("store")))


@pytest.fixture
def doc(pristine: Doc) -> Doc:
    return copy.deepcopy(pristine)


def shuffled(value: Any, rng: random.Random) -> Any:
    """The same JSON value with every object's keys in a random insertion order."""
    if isinstance(value, dict):
        keys = list(value)
        rng.shuffle(keys)
        return {k: shuffled(value[k], rng) for k in keys}
    if isinstance(value, list):
        return [shuffled(v, rng) for v in value]
    return value


# -- what passes ----------------------------------------------------------------------------


def test_the_factory_catalog_is_valid(doc: Doc) -> None:
    assert validate_catalog(doc) == doc


def test_qt_zero_implicit_texel_addressing_is_a_knob_value(doc: Doc) -> None:
    doc["variants"]["16"][0]["knobs"]["qt"] = 0
    assert validate_catalog(doc)["variants"]["16"][0]["knobs"]["qt"] == 0
    for bad in (9, 1, False):
        doc["variants"]["16"][0]["knobs"]["qt"] = bad
        with pytest.raises(CatalogError, match="qt"):
            validate_catalog(doc)


def test_validation_does_not_change_its_input(doc: Doc) -> None:
    before = copy.deepcopy(doc)
    validate_catalog(doc)
    assert doc == before


def test_validation_normalizes_numbers_tuples_and_absent_optionals(doc: Doc) -> None:
    doc["baseline"]["psnr_db"] = 30
    del doc["baseline"]["ssim"]
    doc["widths"] = tuple(doc["widths"])
    out = validate_catalog(doc)
    assert isinstance(out["baseline"]["psnr_db"], float)
    assert out["baseline"]["ssim"] is None
    assert out["widths"] == [16, 32]


def test_null_quality_fields_are_allowed(doc: Doc) -> None:
    doc["baseline"].update(psnr_gt_db=None, ssim=None, ssim_gt=None)
    assert validate_catalog(doc)["baseline"]["ssim_gt"] is None


def test_scene_and_provenance_keep_free_form_keys(doc: Doc) -> None:
    doc["scene"]["camera_defaults"] = {"fov": 40}
    doc["provenance"]["versions"] = {"jax": "0.10"}
    out = validate_catalog(doc)
    assert out["scene"]["camera_defaults"] == {"fov": 40}  # type: ignore[typeddict-item]
    assert out["provenance"]["versions"] == {"jax": "0.10"}


@settings(max_examples=25)
@given(rng=st.randoms(use_true_random=False))
def test_key_order_does_not_change_canonical_bytes(pristine: Doc, rng: random.Random) -> None:
    doc = copy.deepcopy(pristine)
    assert canonical_bytes(validate_catalog(shuffled(doc, rng))) == canonical_bytes(
        validate_catalog(doc)
    )


def test_canonical_bytes_are_compact_sorted_json(doc: Doc) -> None:
    data = canonical_bytes(validate_catalog(doc))
    assert data == json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()


def test_canonical_bytes_round_trip(doc: Doc) -> None:
    valid = validate_catalog(doc)
    assert validate_catalog(json.loads(canonical_bytes(valid))) == valid


def test_catalog_blobs_names_every_referenced_blob(tmp_path: Path) -> None:
    store = BlobStore(tmp_path)
    doc = make_catalog(store)
    # The factory puts exactly the blobs its catalog references.
    assert catalog_blobs(validate_catalog(doc)) == set(store)


def test_iter_variants_yields_baseline_then_widths_in_order(doc: Doc) -> None:
    ids = [v["id"] for v in iter_variants(validate_catalog(doc))]
    assert ids[0] == "baseline"
    assert [i.split("-")[0] for i in ids[1:]] == ["w16", "w16", "w32", "w32"]


def test_variant_ids_are_the_knobs_ids() -> None:
    k = knobs(bd=4, qp=11)
    assert Knobs.from_dict(16, k).id == "w16-bd4-cf5-cs1-pl9-qp11-qt12-dl6"


# -- what is refused ------------------------------------------------------------------------


def _set(path: str, value: Any) -> Callable[[Doc], None]:
    """A mutation setting the value at a dotted path (``variants.16.0.size_bytes``)."""
    *parents, last = path.split(".")

    def mutate(doc: Doc) -> None:
        node: Any = doc
        for part in parents:
            node = node[int(part)] if isinstance(node, list) else node[part]
        node[int(last) if isinstance(node, list) else last] = value

    return mutate


def _delete(path: str) -> Callable[[Doc], None]:
    *parents, last = path.split(".")

    def mutate(doc: Doc) -> None:
        node: Any = doc
        for part in parents:
            node = node[int(part)] if isinstance(node, list) else node[part]
        del node[last]

    return mutate


def _reverse_front(doc: Doc) -> None:
    doc["variants"]["16"].reverse()


def _duplicate_id(doc: Doc) -> None:
    doc["variants"]["32"][0]["id"] = doc["variants"]["16"][0]["id"]


def _duplicate_camera(doc: Doc) -> None:
    doc["cameras"][2]["split"] = "train"
    doc["cameras"][2]["index"] = 1


def _inconsistent_blob_size(doc: Doc) -> None:
    # Widths 16 and 32 share a geometry blob; give its second mention another size.
    blob = doc["variants"]["32"][0]["blobs"]["geometry"]
    blob["size"] += 1
    doc["variants"]["32"][0]["size_bytes"] += 1


BAD: list[tuple[Callable[[Doc], None], str, str]] = [
    (_delete("schema"), "schema", "required key is missing"),
    (_set("schema", "1"), "schema", "integer schema version"),
    (_set("schema", 0), "schema", "schema version from 1"),
    (_set("extra", 1), "extra", "unknown key"),
    (_set("name", "Lego"), "name", "does not match"),
    (_delete("scene"), "scene", "required key is missing"),
    (_set("scene.type", "indoor"), "scene.type", "synthetic, forward"),
    (_set("scene.resolution", [64]), "scene.resolution", "[width, height]"),
    (_set("scene.resolution", [0, 48]), "scene.resolution[0]", "positive integer"),
    (_set("widths", []), "widths", "at least one width"),
    (_set("widths", [32, 16]), "widths[1]", "strictly ascending"),
    (_set("widths", [16, True]), "widths[1]", "positive integer"),
    (_set("reference.width", 48), "reference.width", "not one of the catalog's widths"),
    (_set("reference.bits", 9), "reference.bits", "from 1 to 8"),
    (_set("reference.views", [-1]), "reference.views[0]", "non-negative integer"),
    (_set("reference.views", [1, 1]), "reference.views", "repeat"),
    (_set("baseline.id", "Base Line"), "baseline.id", "does not match"),
    (_set("baseline.width", 48), "baseline.width", "not one of"),
    (_set("baseline.knobs.bd", 0), "baseline.knobs.bd", "from 1 to 8"),
    (_set("baseline.knobs.qp", 15), "baseline.knobs.qp", "from 6 to 14"),
    (_delete("baseline.knobs.qt"), "baseline.knobs.qt", "required key is missing"),
    (_set("baseline.knobs.cf", 2.0), "baseline.knobs.cf", "from 0 to 10"),
    (_set("baseline.psnr", 30.0), "baseline.psnr", "unknown key"),
    (_delete("variants.32"), "variants.32", "required key is missing"),
    (_set("variants.48", []), "variants.48", "unknown key"),
    (_set("variants.16", []), "variants.16", "at least one variant"),
    (_set("variants.16.1.size_bytes", -1), "variants.16[1].size_bytes", "non-negative integer"),
    (_set("variants.16.0.size_bytes", 1), "variants.16[0].size_bytes", "sum of its blob sizes"),
    (_set("variants.16.0.width", 32), "variants.16[0].width", "expected 16"),
    (_reverse_front, "variants.16[1].size_bytes", "sorted by size_bytes ascending"),
    (_duplicate_id, "variants.32[0].id", "duplicate variant id"),
    (_set("variants.16.0.psnr_db", float("nan")), "variants.16[0].psnr_db", "number from 0"),
    (_set("variants.16.0.psnr_db", True), "variants.16[0].psnr_db", "a boolean"),
    (_set("variants.16.0.psnr_db", 100.5), "variants.16[0].psnr_db", "to 100"),
    (_set("variants.16.0.psnr_gt_db", "27"), "variants.16[0].psnr_gt_db", "the string"),
    (_set("variants.32.1.ssim", 1.5), "variants.32[1].ssim", "from -1 to 1"),
    (_delete("variants.16.0.blobs.mlp"), "variants.16[0].blobs.mlp", "required key"),
    (_set("variants.16.0.blobs.extra", {}), "variants.16[0].blobs.extra", "unknown key"),
    (
        _set("variants.16.0.blobs.feat0.sha256", "AB" * 32),
        "variants.16[0].blobs.feat0.sha256",
        "64 lowercase hex",
    ),
    (
        _set("variants.16.0.blobs.feat1.media_type", "png"),
        "variants.16[0].blobs.feat1.media_type",
        "image/png",
    ),
    (_inconsistent_blob_size, "variants.32[0].blobs.geometry.size", "same blob"),
    (_set("cameras", {}), "cameras", "expected a list"),
    (_set("cameras.0.c2w", [[1.0] * 4] * 3), "cameras[0].c2w", "4×4"),
    (_set("cameras.1.c2w.2.3", "x"), "cameras[1].c2w[2][3]", "finite number"),
    (_set("cameras.0.fx", 0.0), "cameras[0].fx", "greater than 0"),
    (_set("cameras.0.image", ""), "cameras[0].image", "non-empty string"),
    (_delete("cameras.2.height"), "cameras[2].height", "required key"),
    (_duplicate_camera, "cameras[2]", "duplicate camera train:1"),
    (_set("provenance", [1]), "provenance", "expected an object"),
    (_set("provenance.timings.train_s", float("inf")), "provenance.timings.train_s", "finite"),
    (_set("provenance.host", object()), "provenance.host", "not JSON"),
]


@pytest.mark.parametrize(("mutate", "path", "problem"), BAD, ids=[p for _, p, _ in BAD])
def test_a_bad_document_is_refused_naming_its_json_path(
    doc: Doc, mutate: Callable[[Doc], None], path: str, problem: str
) -> None:
    mutate(doc)
    with pytest.raises(CatalogError) as info:
        validate_catalog(doc)
    assert info.value.path == path
    assert str(info.value).startswith(f"{path}: ")
    assert problem in str(info.value)
    assert info.value.http_status == 400


@pytest.mark.parametrize("value", [[], "catalog", None])
def test_a_non_object_is_refused(value: Any) -> None:
    with pytest.raises(CatalogError, match="expected a JSON object"):
        validate_catalog(value)


def test_a_newer_schema_says_to_upgrade_before_anything_else() -> None:
    with pytest.raises(CatalogError, match="upgrade nerfhub") as info:
        validate_catalog({"schema": CATALOG_SCHEMA + 1, "whatever": "changed"})
    assert f"schema {CATALOG_SCHEMA + 1} is newer" in str(info.value)


def test_catalog_error_is_an_input_error() -> None:
    assert issubclass(CatalogError, InputError)


# -- scene names ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["lego", "fern-2", "a", "v1.2_b", "0" * 64])
def test_good_scene_names_pass(name: str) -> None:
    assert check_scene_name(name) == name


@pytest.mark.parametrize(
    "name", ["", "Lego", "../etc", "a/b", ".hidden", "-x", "a b", "x" * 65, "lego\n", "é"]
)
def test_bad_scene_names_are_refused_naming_the_rule(name: str) -> None:
    with pytest.raises(InvalidSceneName, match="starting with a letter or digit") as info:
        check_scene_name(name)
    assert repr(name)[:40] in str(info.value)
    assert isinstance(info.value, InputError)
