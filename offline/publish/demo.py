"""``nerfhub demo``'s pipeline: one scene built into the home's store once, then served.

The home (``$NERFHUB_HOME`` or ``~/.cache/nerfhub``) holds the rendered built-in scene in
``scenes/builtin`` and the store the demo serves in ``store``. ``build_demo`` renders the
built-in scene unless it is there (or takes a dataset folder instead), and builds it
(``build_scene``: train, profile, publish) unless its catalog is published already; an
interrupted demo resumes like ``nerfhub build``. Serving is the CLI's (``nerfhub.server``).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.schema import check_scene_name
from nerfhub.cache.store import BlobStore
from nerfhub.offline.data.builtin import write_builtin_scene
from nerfhub.offline.data.builtin_scene import BuiltinSceneConfig
from nerfhub.offline.data.info import describe, format_info
from nerfhub.offline.data.load import load_dataset
from nerfhub.offline.profile.profiler import ProfileConfig
from nerfhub.offline.publish.build import build_scene, format_summary, scene_work
from nerfhub.offline.runtime.jax_cache import home as default_home
from nerfhub.offline.runtime.progress import SearchProgress, StageProgress
from nerfhub.offline.train.presets import TrainConfig

#: the scene name of the built-in scene
BUILTIN = "builtin"
#: the built-in scene as the demo renders it: 200×200 views, so the ``tiny`` preset trains
#: texel patches fine enough for the viewer's 800×800 canvas at the demo's few minutes
#: (docs/results/training.md § The demo's scene)
DEMO_SCENE = BuiltinSceneConfig(size=200)


def demo_scene_name(data: Path | None) -> str:
    """The demo's scene name: ``builtin``, or ``--data``'s folder name made a scene name."""
    if data is None:
        return BUILTIN
    return check_scene_name(
        re.sub(r"[^a-z0-9-]+", "-", data.resolve().name.lower()).strip("-")[:48] or "scene"
    )


@dataclass(frozen=True)
class Demo:
    """Where a demo's files live: ``home``, and the dataset it builds (None: built-in)."""

    home: Path
    data: Path | None
    #: the scene's name in the store's catalog
    name: str

    @classmethod
    def at(cls, home: Path | None, data: Path | None = None) -> Demo:
        """The demo of ``data`` in ``home`` (None: ``$NERFHUB_HOME`` or ``~/.cache/nerfhub``)."""
        return cls(default_home() if home is None else home, data, demo_scene_name(data))

    @property
    def store(self) -> Path:
        return self.home / "store"

    @property
    def scene_dir(self) -> Path:
        """The dataset folder: ``data``, or the built-in scene's in the home."""
        return self.data if self.data is not None else self.home / "scenes" / BUILTIN


def build_demo(
    demo: Demo,
    training: TrainConfig,
    profiling: ProfileConfig,
    *,
    render_progress: Callable[[int, int], None] | None = None,
    train_progress: StageProgress | None = None,
    profile_progress: SearchProgress | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any] | None:
    """Render the built-in scene unless it is there, then build it into ``demo.store``
    unless its catalog is published already. Returns ``build_scene``'s report, or None when
    there was nothing to build. ``training`` is validated by the caller, so that bad
    settings stop the demo before it writes anything."""
    scene_dir = demo.scene_dir
    if demo.data is None and not (scene_dir / "transforms_train.json").exists():
        log(f"building the built-in scene into {scene_dir} ...")
        write_builtin_scene(scene_dir, DEMO_SCENE, progress=render_progress)
    elif demo.data is None:
        log(f"the built-in scene is already built in {scene_dir}")
    log(format_info(describe(load_dataset(scene_dir, load_images=False))))
    if demo.name in Catalogs(BlobStore(demo.store)).names():
        log(f"\nscene {demo.name!r} is already published in {demo.store}")
        return None
    work = scene_work(demo.store, demo.name)
    stages = {
        "train": f"\ntraining it with the {training.preset} preset into {work} "
        "(resumes if interrupted) ...",
        "profile": "\nprofiling every width (NSGA-II) and publishing the Pareto variants ...",
    }
    report = build_scene(
        scene_dir,
        demo.store,
        demo.name,
        training,
        profiling,
        provenance={"preset": training.preset, "dataset": str(demo.data or BUILTIN)},
        train_progress=train_progress,
        profile_progress=profile_progress,
        log=log,
        on_stage=lambda stage: log(stages[stage]),
    )
    log(format_summary(report))
    return report
