"""Profiling's parallel jobs: one BLAS thread everywhere, worker processes give the
in-process result (paper §3.3.1)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from nerfhub.offline.profile.parallel import one_blas_thread
from nerfhub.offline.profile.profiler import ProfileConfig, profile_scene
from nerfhub.offline.profile.search import SearchConfig
from nerfhub.offline.publish.build import scene_work
from tests.offline.training_fixtures import copy_of_small_training

pytestmark = pytest.mark.slow

SMALL = ProfileConfig(search=SearchConfig(), views=3, workers=1)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("store")
    copy_of_small_training(tmp_path_factory, scene_work(root, "small") / "train")
    return root


def test_profiling_computes_on_one_blas_thread_and_gives_the_rest_back() -> None:
    from threadpoolctl import threadpool_info

    def blas_threads() -> set[int]:
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    before = blas_threads()
    assert before  # numpy's OpenBLAS is there to limit
    with one_blas_thread():
        assert blas_threads() == {1}
    assert blas_threads() == before


@pytest.mark.parametrize("warm_start", [True, False], ids=["chained", "independent"])
def test_parallel_width_workers_give_the_in_process_result(
    store: Path, tmp_path: Path, warm_start: bool
) -> None:
    work = scene_work(store, "small") / "train"
    search = replace(SMALL.search, max_generations=2, pop_size=20, seed=3, warm_start=warm_start)
    cfg = replace(SMALL, search=search)
    one = profile_scene(work / "model", work / "baseline", tmp_path / "a", cfg, log=lambda _: None)
    two = profile_scene(
        work / "model",
        work / "baseline",
        tmp_path / "b",
        replace(cfg, workers=2),
        log=lambda _: None,
    )
    for w in one.widths:
        assert [p.to_json() for p in one.widths[w].evaluated] == [
            p.to_json() for p in two.widths[w].evaluated
        ]
