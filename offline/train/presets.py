"""Training presets: one frozen base, each preset a named ``dataclasses.replace`` of it.

``tiny``    the built-in scene as the demo renders it (200×200), in minutes on a CPU; the
            demo, and cut down further, the tests.
``default`` synthetic scenes at their own resolution up to 400×400, forward-facing at
            504×378 (LLFF's ``images_8``), on a CPU (training times and PSNRs:
            docs/results/training.md).
``paper``   the paper's resolutions (800×800, 1008×756) and finer grids, for a GPU: JAX uses
            a CUDA build of jaxlib when one is installed, nothing else changes.

Every value can be overridden from the CLI with ``--set SECTION.FIELD=VALUE`` (for
example ``--set field.fine_steps=3000 --set texels.batch=16384``); ``parse_override``
checks the name and converts the value to the field's type.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Iterable
from dataclasses import dataclass, fields, replace
from dataclasses import field as dc_field
from typing import Any, Literal

from nerfhub.errors import InputError
from nerfhub.offline.train.field import FieldConfig
from nerfhub.offline.train.smf import SMFConfig
from nerfhub.offline.train.texel_schedule import TexelTrainConfig

#: ``TrainConfig.synthetic_box`` choices
SyntheticBox = Literal["hull", "bounds"]
SYNTHETIC_BOXES: tuple[str, ...] = typing.get_args(SyntheticBox)


@dataclass(frozen=True)
class TrainConfig:
    """The whole offline training recipe of one scene (issue #3)."""

    #: preset name, recorded in the representation's provenance
    preset: str = "default"
    #: image width training and rendering use for synthetic scenes (None: as stored)
    synthetic_width: int | None = 200
    #: image width for forward-facing scenes (None: as stored in the chosen images_N)
    forward_width: int | None = 252
    #: stage 1: the grid field that gives geometry
    field: FieldConfig = dc_field(default_factory=FieldConfig)
    #: ``field.step_voxels`` for forward-facing scenes (None: ``field.step_voxels``). Their
    #: rays cross the whole NDC depth, most of it occupied, so the field stage is sample-
    #: bound; one voxel apart trains faster at the same PSNR (docs/training.md § Stages)
    forward_step_voxels: float | None = 1.0
    #: ``field.fine_steps`` for forward-facing scenes (None: ``field.fine_steps``). A forward
    #: scene's few views are overfit by a long fine phase, which lowers its test PSNR
    #: (docs/training.md § Stages); the ``default`` preset sets 600
    forward_fine_steps: int | None = None
    #: ``field.tv_weight`` for forward-facing scenes (None: ``field.tv_weight``). The
    #: ``default`` preset trains synthetic fields without TV (0), where it changes no PSNR
    #: and costs step time, and keeps 1e-5 here, where the few views overfit
    #: (docs/training.md § Stages)
    forward_tv_weight: float | None = None
    #: ``field.mask_weight`` for forward-facing scenes (None: ``field.mask_weight``), whose
    #: rays are pulled towards opacity 1. The presets set 0.03 here and 3.0 for synthetic
    #: scenes, the best of the weights compared in docs/training.md § Stages
    forward_mask_weight: float | None = None
    #: ``field.resolution`` for forward-facing scenes (None: ``field.resolution``)
    forward_resolution: int | None = None
    #: cameras midway between neighbouring training cameras of a forward-facing scene
    #: (``pseudo.midway_cameras``): the triangles they see survive visibility culling and
    #: the field's render of them joins texel training as extra targets (0: none)
    forward_pseudo_views: int = 0
    #: the field's box for synthetic scenes with masks: ``bounds`` (NeRF-synthetic's nominal
    #: [-1.5, 1.5]³) or ``hull`` (the smallest cube holding the masks' visual hull,
    #: ``hull.hull_box``: the same nodes, finer voxels). With the current surface extraction
    #: ``hull`` bakes no better and costs more triangles and training time
    #: (docs/training.md § Stages), so the presets keep ``bounds``
    synthetic_box: SyntheticBox = "bounds"
    #: iso level of marching cubes, as the opacity of one voxel of material; None: chosen
    #: on the training views (``surface_level.choose_surface_alpha``: the masks' IoU, or for
    #: photographs the most opaque level without holes). A binarized field
    #: (``field.binary_steps``) always uses its ``field.binary_alpha``
    surface_alpha: float | None = None
    #: texels per pixel along a side of the training views: each triangle's patch is sized
    #: so a texel covers about ``1 / texel_density`` pixels of the median triangle in its
    #: best view (``surface.choose_patch``); ignored when ``patch`` is set
    texel_density: float = 1.0
    #: texels along a triangle's side (``offline/scene/patches.py``): 1 = one texel per
    #: triangle; None: from ``texel_density``
    patch: int | None = None
    #: G-buffer supersampling (the viewer's, MobileNeRF's: 2)
    supersample: int = 2
    #: stage 3: texels + slimmable MLP (constrained progressive training, paper §3.1.1)
    texels: TexelTrainConfig = dc_field(default_factory=TexelTrainConfig)
    #: stage 4: selected MLP fine-tuning (paper §3.1.2)
    smf: SMFConfig = dc_field(default_factory=SMFConfig)
    #: also train the MobileNeRF-procedure baseline (width 16, no progressive, no SMF)
    baseline: bool = True
    seed: int = 0

    def validate(self) -> TrainConfig:
        self.field.validate()
        if self.synthetic_box not in SYNTHETIC_BOXES:
            raise InputError(
                f"synthetic_box must be one of {', '.join(SYNTHETIC_BOXES)}, got "
                f"{self.synthetic_box!r}"
            )
        if self.surface_alpha is not None and not 0.0 < self.surface_alpha < 1.0:
            raise InputError(f"surface_alpha must be in (0, 1), got {self.surface_alpha}")
        if not 0.0 < self.texel_density <= 8.0:
            raise InputError(f"texel_density must be in (0, 8], got {self.texel_density}")
        if self.patch is not None and not 1 <= self.patch <= 32:
            raise InputError(f"patch must be 1..32 or None, got {self.patch}")
        if not 1 <= self.supersample <= 4:
            raise InputError(f"supersample must be 1..4, got {self.supersample}")
        if self.forward_step_voxels is not None and not 0 < self.forward_step_voxels <= 4:
            raise InputError(
                f"forward_step_voxels must be in (0, 4] or None, got {self.forward_step_voxels}"
            )
        for name in ("forward_tv_weight", "forward_mask_weight"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise InputError(f"{name} must be >= 0 or None, got {value}")
        if self.forward_pseudo_views < 0:
            raise InputError(f"forward_pseudo_views must be >= 0, got {self.forward_pseudo_views}")
        if self.forward_fine_steps is not None and self.forward_fine_steps < 1:
            raise InputError(
                f"forward_fine_steps must be >= 1 or None, got {self.forward_fine_steps}"
            )
        if self.forward_resolution is not None and not (
            self.field.coarse_resolution <= self.forward_resolution <= 1024
        ):
            raise InputError(
                f"forward_resolution must be in [field.coarse_resolution, 1024] or None, got "
                f"{self.forward_resolution}"
            )
        for name in ("synthetic_width", "forward_width"):
            v = getattr(self, name)
            if v is not None and v < 8:
                raise InputError(f"{name} must be >= 8 or None, got {v}")
        return self

    def with_seed(self) -> TrainConfig:
        """Propagate the top-level seed into every stage."""
        return replace(
            self,
            field=replace(self.field, seed=self.seed),
            texels=replace(self.texels, seed=self.seed),
            smf=replace(self.smf, seed=self.seed),
        )


# The base every preset derives from (the comparisons behind each choice:
# docs/training.md § Stages, docs/results/training.md):
# - texel smoothness 0.3: a prior on neighbouring texels that raises test PSNR;
# - widths sampled ∝ 1/width (paper §3.1.1 samples "randomly", no distribution named): the
#   narrow widths join last and have the least capacity, and this keeps the progressive
#   w16 within its bound of the baseline;
# - field opacity trained to the masks (photographs: to 1), 3.0 for synthetic scenes, 0.03
#   for forward ones: without it a light surface over the white background becomes a
#   half-transparent sheet that the binary-alpha mesh shows full of holes;
# - pseudo views between a forward scene's photographs (offline/train/pseudo.py) keep the
#   triangles only those in-between views see.
_BASE = TrainConfig(
    field=FieldConfig(mask_weight=3.0),
    forward_mask_weight=0.03,
    forward_pseudo_views=32,
    texels=TexelTrainConfig(smooth_weight=0.3, width_sampling="inverse"),
)

PRESETS: dict[str, TrainConfig] = {
    "tiny": replace(
        _BASE,
        preset="tiny",
        synthetic_width=None,
        forward_width=None,
        # 128³ for 1,200 fine steps: the demo's built-in scene at 200² looks right in the
        # viewer's 800×800 canvas (64³ / 250 steps: a 19 dB field, 26 dB model on its test
        # view; this: 29 dB, 29 dB; docs/results/training.md § The demo's scene)
        field=replace(
            _BASE.field,
            coarse_resolution=48,
            resolution=128,
            coarse_steps=300,
            fine_steps=1200,
            batch_rays=2048,
            checkpoint_every=300,
        ),
        texels=replace(
            _BASE.texels,
            steps_widest=400,
            steps_per_width=150,
            steps_final=150,
            batch=4096,
            checkpoint_every=200,
        ),
        smf=replace(_BASE.smf, steps=120, lr=3e-3, batch=4096, checkpoint_every=240),
    ),
    "default": replace(
        _BASE,
        preset="default",
        synthetic_width=400,
        forward_width=504,
        # synthetic scenes too sample one voxel apart: faster at the same field PSNR
        # (benchmarks/bench_field.py --compare spacing; docs/training.md § Stages)
        # synthetic fields at 224³ for 10,000 fine steps: the field is the ceiling of the
        # mesh (lego at 400²: 160³ / 2,000 steps 27.69 dB, 160³ / 6,000 28.63, 224³ /
        # 10,000 30.33; docs/results/training.md § The field); forward scenes keep 160³
        field=replace(
            _BASE.field,
            coarse_resolution=64,
            resolution=224,
            coarse_steps=400,
            fine_steps=10000,
            step_voxels=1.0,
            # no TV on synthetic fields: the same PSNR, a faster field stage
            # (docs/training.md § Stages)
            tv_weight=0.0,
            checkpoint_every=500,
        ),
        forward_resolution=160,
        forward_fine_steps=600,
        forward_tv_weight=1e-5,
        # the widest alone 6,000 steps, each join 2,000, the quantized phase 5,000: the
        # narrow widths get final steps of their own (twice the steps of 3,000 / 1,000 /
        # 2,500: lego w16 +0.34, w64 +0.19 dB on the same field)
        texels=replace(_BASE.texels, steps_widest=6000, steps_per_width=2000, steps_final=5000),
        smf=replace(_BASE.smf, steps=600, lr=3e-3),
    ),
    "paper": replace(
        _BASE,
        preset="paper",
        synthetic_width=800,
        forward_width=1008,
        field=replace(
            _BASE.field,
            coarse_resolution=128,
            resolution=384,
            coarse_steps=2000,
            fine_steps=20000,
            batch_rays=8192,
        ),
        texels=replace(
            _BASE.texels, steps_widest=40000, steps_per_width=10000, steps_final=20000, batch=65536
        ),
        smf=replace(_BASE.smf, steps=5000, lr=3e-3, batch=65536),
    ),
}


def preset(name: str) -> TrainConfig:
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r} (choose from: {', '.join(PRESETS)})")
    return PRESETS[name]


def _convert(text: str, kind: Any, name: str) -> Any:
    origin = typing.get_origin(kind)
    args = typing.get_args(kind)
    if text.lower() == "none" and type(None) in args:
        return None
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        kind = next(a for a in args if a is not type(None))
        origin = typing.get_origin(kind)
    try:
        if kind is bool:
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if origin is Literal:  # one of a few names
            if text not in args:
                choices = ", ".join(str(a) for a in args)
                raise InputError(f"--set {name}: {name} must be one of {choices}, got {text!r}")
            return text
        if origin is tuple:
            return tuple(int(v) for v in text.replace(" ", "").split(",") if v)
        if kind in (int, float, str):
            return kind(text)
    except ValueError:
        raise InputError(f"--set {name}: cannot read {text!r} as {kind}") from None
    raise InputError(f"--set {name}: unsupported type {kind}")


def parse_override(config: TrainConfig, assignment: str) -> TrainConfig:
    """Apply one ``SECTION.FIELD=VALUE`` (or top-level ``FIELD=VALUE``) override."""
    if "=" not in assignment:
        raise InputError(f"--set expects NAME=VALUE, got {assignment!r}")
    name, _, text = assignment.partition("=")
    path = name.strip().split(".")
    hints = typing.get_type_hints(TrainConfig)
    if len(path) == 1:
        if path[0] not in hints or dataclasses.is_dataclass(getattr(config, path[0], None)):
            raise InputError(f"--set {name}: no such setting (see `nerfhub train --help`)")
        return replace(config, **{path[0]: _convert(text, hints[path[0]], name)})
    if len(path) != 2 or path[0] not in hints:
        raise InputError(f"--set {name}: no such setting (sections: field, texels, smf)")
    section = getattr(config, path[0])
    if not dataclasses.is_dataclass(section):
        raise InputError(f"--set {name}: {path[0]} is not a section")
    sub_hints = typing.get_type_hints(type(section))
    if path[1] not in {f.name for f in fields(section)}:
        known = ", ".join(f.name for f in fields(section))
        raise InputError(f"--set {name}: {path[0]} has no {path[1]!r} (it has: {known})")
    value = _convert(text, sub_hints[path[1]], name)
    return replace(config, **{path[0]: replace(section, **{path[1]: value})})  # type: ignore[arg-type,type-var]


def training_config(
    name: str,
    overrides: Iterable[str] = (),
    *,
    seed: int | None = None,
    baseline: bool = True,
) -> TrainConfig:
    """Preset ``name`` with the CLI's ``--set`` assignments, ``--seed`` and ``--no-baseline``
    applied (``nerfhub train``, ``build`` and ``demo``)."""
    config = preset(name)
    for assignment in overrides:
        config = parse_override(config, assignment)
    if seed is not None:
        config = replace(config, seed=seed)
    if not baseline:
        config = replace(config, baseline=False)
    return config


def describe_settings() -> str:
    """The overridable settings with their defaults, for ``--help``."""
    lines = []
    for section in ("field", "texels", "smf"):
        obj = getattr(_BASE, section)
        lines.append(f"  {section}: " + ", ".join(f.name for f in fields(obj)))
    top = [f.name for f in fields(TrainConfig) if f.name not in ("field", "texels", "smf")]
    lines.append("  (top level): " + ", ".join(top))
    return "\n".join(lines)
