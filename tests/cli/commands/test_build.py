"""Faults of ``nerfhub build`` (cli/commands/build.py, ``build_scene``; issue 8): kill -9
during training and during profiling, then rerun — it resumes, and the catalog equals an
uninterrupted run's; a worker process lost mid-profiling costs only its job. Every build
here is a real ``python -m nerfhub build`` subprocess on the small built-in scene with the
CI-sized settings of the offline tests.

The reference build runs in-process (``--workers 1``); the faulty ones on a LocalCluster of
two worker processes (``--workers 2``; the default on more than 2 CPUs), so equality also
shows that the distributed path builds what the sequential one builds. Catalogs are
compared whole except the two wall-clock timings in their provenance (``training_seconds``,
``profile_seconds``); the catalog's own sha256 and generation differ only through those.
"""

from __future__ import annotations

import copy
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import psutil
import pytest

from nerfhub.cache.catalog import Catalogs, check_blobs_present
from nerfhub.cache.store import BlobStore
from tests.offline.training_fixtures import shared_small_training, small_overrides

pytestmark = pytest.mark.slow

NAME = "small"
PROFILE_ARGS = ["--views", "3", "--generations", "4", "--population", "20"]
TIMEOUT_S = 300
#: provenance fields that are wall-clock timings (they differ between any two runs)
TIMINGS = ("training_seconds", "profile_seconds")


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small scene of the offline tests, whose training the test session shares."""
    return shared_small_training(tmp_path_factory)[0]


def _command(data: Path, store: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "nerfhub",
        "build",
        str(data),
        "--store",
        str(store),
        "--name",
        NAME,
        "--preset",
        "tiny",
        *small_overrides(),
        *PROFILE_ARGS,
        *extra,
    ]


LOCAL_CLUSTER = ("--workers", "2")


def _build(data: Path, store: Path, *extra: str) -> None:
    log = store.parent / f"{store.name}.log"
    with log.open("ab") as out:
        rc = subprocess.run(
            _command(data, store, *extra), stdout=out, stderr=subprocess.STDOUT, timeout=TIMEOUT_S
        ).returncode
    assert rc == 0, log.read_text()[-3000:]


def _start(data: Path, store: Path) -> tuple[subprocess.Popen[bytes], Path]:
    log = store.parent / f"{store.name}.log"
    out = log.open("ab")
    # a LocalCluster of 2 worker processes (the default on more than 2 CPUs)
    proc = subprocess.Popen(
        _command(data, store, *LOCAL_CLUSTER), stdout=out, stderr=subprocess.STDOUT
    )
    out.close()
    return proc, log


def _wait_for(proc: subprocess.Popen[bytes], ready: Callable[[], bool], log: Path) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while not ready():
        assert proc.poll() is None, f"the build ended before the stage: {log.read_text()[-2000:]}"
        assert time.monotonic() < deadline, "the stage never started"
        time.sleep(0.05)


def _workers(proc: subprocess.Popen[bytes]) -> list[psutil.Process]:
    """The build's Dask worker processes (children spawned by its LocalCluster)."""
    return [
        c
        for c in psutil.Process(proc.pid).children(recursive=True)
        if "spawn_main" in " ".join(c.cmdline())
    ]


def _kill_build(proc: subprocess.Popen[bytes]) -> None:
    """kill -9 the build; its LocalCluster's workers must go too (they would hold the memo)."""
    children = psutil.Process(proc.pid).children(recursive=True)
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait(30) == -signal.SIGKILL
    _, alive = psutil.wait_procs(children, timeout=30)
    assert not alive, f"worker processes outlived the killed build: {alive}"


def _catalog(store: Path) -> dict[str, Any]:
    blobs = BlobStore(store)
    doc = Catalogs(blobs).get(NAME).document
    check_blobs_present(doc, blobs)
    out: dict[str, Any] = copy.deepcopy(dict(doc))
    for field in TIMINGS:
        assert field in out["provenance"]
        del out["provenance"][field]
    return out


def _trained_copy(reference: Path, store: Path) -> None:
    """A store whose scene is trained (the reference's training) but not yet profiled."""
    shutil.copytree(reference / "work" / NAME / "train", store / "work" / NAME / "train")


@pytest.fixture(scope="module")
def reference(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The uninterrupted build. Its training is the session's shared one (``train_scene``
    with ``small_config()`` in a test process, the same settings as ``small_overrides()``): the
    build finds it trained with the same stage fingerprints and profiles it, so every
    catalog compared with this one also shows that ``nerfhub build`` trains what
    ``train_scene`` trains (and the suite trains this scene once less)."""
    store = tmp_path_factory.mktemp("reference") / "store"
    shutil.copytree(shared_small_training(tmp_path_factory)[1], store / "work" / NAME / "train")
    _build(data, store, "--workers", "1")
    assert "already trained" in (store.parent / f"{store.name}.log").read_text()
    return store


def test_killed_during_training_resumes_to_the_uninterrupted_catalog(
    data: Path, reference: Path, tmp_path: Path
) -> None:
    store = tmp_path / "store"
    ckpt = store / "work" / NAME / "train" / "work" / "field.ckpt.npz"
    proc, log = _start(data, store)
    _wait_for(proc, ckpt.exists, log)
    _kill_build(proc)
    assert not (store / "work" / NAME / "train" / "model").exists()
    # resumed in this process: the cluster's start and its workers' compiles are slow,
    # and the resume is the checkpoints' either way (the kill above had the cluster)
    _build(data, store, "--workers", "1")
    assert _catalog(store) == _catalog(reference)


def test_killed_during_profiling_resumes_to_the_uninterrupted_catalog(
    data: Path, reference: Path, tmp_path: Path
) -> None:
    store = tmp_path / "store"
    _trained_copy(reference, store)
    proc, log = _start(data, store)
    _wait_for(proc, lambda: "\nbaseline:" in log.read_text(), log)  # the searches are running
    time.sleep(1.0)
    _kill_build(proc)
    assert list((store / "work" / NAME / "profile").glob("memo-*"))
    assert Catalogs(BlobStore(store)).names() == []
    _build(data, store, *LOCAL_CLUSTER)
    assert _catalog(store) == _catalog(reference)


def test_a_worker_lost_mid_profiling_costs_only_its_job(
    data: Path, reference: Path, tmp_path: Path
) -> None:
    store = tmp_path / "store"
    _trained_copy(reference, store)
    proc, log = _start(data, store)
    _wait_for(proc, lambda: "\nbaseline:" in log.read_text(), log)
    time.sleep(1.0)
    workers = _workers(proc)
    assert len(workers) >= 2
    workers[0].kill()
    assert proc.wait(TIMEOUT_S) == 0, log.read_text()[-3000:]
    assert not workers[0].is_running()
    assert _catalog(store) == _catalog(reference)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_build_on_a_dask_scheduler_and_its_workers_gives_the_same_catalog(
    data: Path, reference: Path, tmp_path: Path
) -> None:
    """``dask scheduler`` + ``dask worker ADDR`` as docs/deploy-dask.md runs them, then
    ``nerfhub build … --scheduler tcp://…`` (the trained scene: the profiling jobs run there)."""
    dask = str(Path(sys.executable).with_name("dask"))
    addr = f"tcp://127.0.0.1:{_free_port()}"
    sched_log, work_log = (
        (tmp_path / "scheduler.log").open("wb"),
        (tmp_path / "worker.log").open("wb"),
    )
    port = addr.rsplit(":", 1)[1]
    cluster = [
        subprocess.Popen(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", port, "--no-dashboard"],
            stdout=sched_log,
            stderr=subprocess.STDOUT,
        )
    ]
    try:
        cluster.append(
            subprocess.Popen(
                [dask, "worker", addr, "--nworkers", "2", "--nthreads", "1", "--no-dashboard"],
                stdout=work_log,
                stderr=subprocess.STDOUT,
            )
        )
        store = tmp_path / "store"
        _trained_copy(reference, store)
        _build(data, store, "--scheduler", addr)
        assert _catalog(store) == _catalog(reference)
        text = (tmp_path / "worker.log").read_text()
        assert "Registered to" in text, text[-2000:]
    finally:
        for p in reversed(cluster):
            p.terminate()
            p.wait(30)
        sched_log.close()
        work_log.close()
