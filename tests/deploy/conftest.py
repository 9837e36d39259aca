"""A store for the topology tests, and the running topology (origin, two edges, Varnish).

The front-cache tests share one topology per module (nothing there breaks it); each fault
test starts its own. Without ``varnishd`` the tests skip, naming the setup step that
installs it (``scripts/setup.sh --browser`` runs ``apt-get install varnish`` as root).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.lut import LUTStore, validate_report
from nerfhub.cache.store import BlobStore
from tests.cache.factories import make_catalog
from tests.deploy.topology import VARNISHD, Topology, topology
from tests.server.test_conditional import CASES

#: the bigger blob: a few fills' worth of chunks, for slow transfers and load
BIG = 2 << 20

#: device classes with a smoothness table (so the device class changes the answer):
#: ``fast-gpu`` renders every width at 60 fps, ``slow-phone`` only width 16 at 30
LUTS = {
    "fast-gpu": {"16": 120.0, "32": 90.0},
    "slow-phone": {"16": 31.0, "32": 12.0},
}


def need_varnish() -> None:
    if VARNISHD is None:
        pytest.skip(
            "varnishd is not installed: `scripts/setup.sh --browser` (as root) installs "
            "Debian's varnish, or run `apt-get install varnish`"
        )


def build_store(root: Path) -> dict[str, object]:
    """Two scenes, the RFC table's blobs, a 2 MiB blob and two LUTs; what was put."""
    blobs = BlobStore(root)
    catalogs = Catalogs(blobs)
    demo = make_catalog(blobs, name="demo", widths=(16, 32))
    catalogs.publish("demo", demo)
    catalogs.publish("other.scene", make_catalog(blobs, name="other.scene", widths=(16,)))
    for case in CASES:
        blobs.put(case.blob)
    big = os.urandom(BIG)
    big_sha = blobs.put(big)
    luts = LUTStore(root)
    for dclass, fps in LUTS.items():
        report = {
            "scene_type": "synthetic",
            "fps": fps,
            "duration_s": 20.0,
            "canvas": [800, 800],
        }
        luts.add(validate_report(report, device_class=dclass))
    return {"demo": demo, "big": big, "big_sha": big_sha}


@pytest.fixture(scope="module")
def deploy_store(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    root = tmp_path_factory.mktemp("deploy") / "store"
    return root, build_store(root)


@pytest.fixture(scope="module")
def front(
    tmp_path_factory: pytest.TempPathFactory, deploy_store: tuple[Path, dict[str, object]]
) -> Iterator[Topology]:
    need_varnish()
    run = tmp_path_factory.mktemp("front")
    with topology(run, deploy_store[0]) as t:
        yield t
