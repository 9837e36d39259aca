"""``load_dataset``: open a dataset folder of any layout nerfhub reads.

The layout is detected from the files present (``dataset.detect_format``), then its own
loader (``blender.py``, ``llff.py``) reads it into a ``SceneDataset``. This dispatcher sits
above the loaders, which import the types of ``dataset.py`` and nothing above them.
"""

from __future__ import annotations

from pathlib import Path

from nerfhub.errors import InputError
from nerfhub.offline.data.blender import load_blender
from nerfhub.offline.data.dataset import SceneDataset, detect_format
from nerfhub.offline.data.llff import load_llff


def load_dataset(
    root: Path | str,
    *,
    splits: tuple[str, ...] | None = None,
    downscale: int = 1,
    load_images: bool = True,
    llff_factor: int | None = None,
) -> SceneDataset:
    """Open a dataset folder of either layout.

    Args:
        root: the dataset folder.
        splits: which splits to load (default: all the layout has).
        downscale: extra integer downscale by area averaging (1 = none).
        load_images: decode the images (False: cameras and validated headers only).
        llff_factor: LLFF only, which ``images_N`` folder to read (default: the smallest
            N present, i.e. the largest images).
    """
    root = Path(root)
    if isinstance(downscale, bool) or not isinstance(downscale, int) or downscale < 1:
        raise InputError(f"downscale must be an integer >= 1, got {downscale!r}")
    fmt = detect_format(root)
    if fmt == "blender":
        return load_blender(root, splits=splits, downscale=downscale, load_images=load_images)
    return load_llff(
        root, splits=splits, downscale=downscale, load_images=load_images, factor=llff_factor
    )
