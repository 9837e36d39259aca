"""Presets and --set overrides."""

from __future__ import annotations

from pathlib import Path

import pytest

from nerfhub.errors import InputError
from nerfhub.offline.train.presets import PRESETS, parse_override, preset


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_is_valid_and_named(name: str) -> None:
    cfg = preset(name).validate()
    assert cfg.preset == name
    assert cfg.texels.widths == (16, 32, 48, 64)
    assert cfg.smf.max_bits == 4


def test_default_preset_uses_the_issue_resolutions() -> None:
    cfg = preset("default")
    assert (cfg.synthetic_width, cfg.forward_width) == (400, 504)
    assert preset("paper").synthetic_width == 800


def test_a_setting_of_the_other_scene_type_keeps_the_field() -> None:
    from nerfhub.offline.train.stages import field_config, stage_fingerprints

    cfg = preset("default")
    changed = parse_override(parse_override(cfg, "forward_width=252"), "forward_resolution=96")
    assert field_config(changed, "forward").resolution == 96
    assert field_config(changed, "synthetic").resolution == cfg.field.resolution
    synthetic = [stage_fingerprints(Path("x"), c, "synthetic") for c in (cfg, changed)]
    assert synthetic[0] == synthetic[1]
    forward = [stage_fingerprints(Path("x"), c, "forward") for c in (cfg, changed)]
    assert forward[0]["field"] != forward[1]["field"]
    wider = parse_override(cfg, "synthetic_width=200")
    assert stage_fingerprints(Path("x"), wider, "forward") == forward[0]
    with pytest.raises(InputError, match="forward_resolution"):
        parse_override(cfg, "forward_resolution=4").validate()


def test_forward_scenes_sample_their_field_a_voxel_apart() -> None:
    from nerfhub.offline.train.stages import field_config, stage_fingerprints

    cfg = preset("default")
    assert field_config(cfg, "forward").step_voxels == 1.0
    assert field_config(cfg, "synthetic") == cfg.field
    assert cfg.field.step_voxels == 1.0  # the default preset: synthetic scenes too
    tiny = preset("tiny")  # the tests' and the demo's preset keeps half a voxel for synthetic
    assert field_config(tiny, "synthetic").step_voxels == 0.5
    assert field_config(tiny, "forward").step_voxels == 1.0
    off = parse_override(cfg, "forward_step_voxels=none")
    assert field_config(off, "forward").step_voxels == cfg.field.step_voxels
    # a changed spacing retrains the field (and so every later stage)
    off = parse_override(cfg, "forward_step_voxels=0.5")
    fp, fp_off = (
        stage_fingerprints(Path("x"), cfg, "forward"),
        stage_fingerprints(Path("x"), off, "forward"),
    )
    assert fp["field"] != fp_off["field"]
    with pytest.raises(InputError, match="forward_step_voxels"):
        parse_override(cfg, "forward_step_voxels=0").validate()


def test_forward_scenes_train_a_shorter_fine_phase() -> None:
    from nerfhub.offline.train.stages import field_config, stage_fingerprints

    cfg = preset("default")
    assert field_config(cfg, "forward").fine_steps == 600
    assert field_config(cfg, "synthetic").fine_steps == cfg.field.fine_steps == 10000
    assert field_config(preset("tiny"), "forward").fine_steps == preset("tiny").field.fine_steps
    off = parse_override(cfg, "forward_fine_steps=none")
    assert field_config(off, "forward").fine_steps == 10000
    fp, fp_off = (
        stage_fingerprints(Path("x"), cfg, "forward"),
        stage_fingerprints(Path("x"), off, "forward"),
    )
    assert fp["field"] != fp_off["field"]
    with pytest.raises(InputError, match="forward_fine_steps"):
        parse_override(cfg, "forward_fine_steps=0").validate()


def test_synthetic_fields_train_without_tv_and_forward_ones_keep_it() -> None:
    from nerfhub.offline.train.stages import field_config, stage_fingerprints

    cfg = preset("default")
    assert field_config(cfg, "synthetic").tv_weight == 0.0
    assert field_config(cfg, "forward").tv_weight == 1e-5
    tiny = preset("tiny")  # unchanged: both scene types train the field's own TV weight
    assert field_config(tiny, "forward").tv_weight == field_config(tiny, "synthetic").tv_weight
    on = parse_override(cfg, "forward_tv_weight=none")
    assert field_config(on, "forward").tv_weight == 0.0
    fp, fp_on = (
        stage_fingerprints(Path("x"), cfg, "forward"),
        stage_fingerprints(Path("x"), on, "forward"),
    )
    assert fp["field"] != fp_on["field"]
    with pytest.raises(InputError, match="forward_tv_weight"):
        parse_override(cfg, "forward_tv_weight=-1").validate()
    with pytest.raises(InputError, match="tv_weight"):
        parse_override(cfg, "field.tv_weight=-1").validate()


def test_every_preset_trains_the_opacity_synthetic_scenes_harder() -> None:
    from nerfhub.offline.train.stages import field_config, stage_fingerprints

    for name in ("tiny", "default", "paper"):
        cfg = preset(name)
        assert field_config(cfg, "synthetic").mask_weight == 3.0
        assert field_config(cfg, "forward").mask_weight == 0.03
    cfg = preset("default")
    same = parse_override(cfg, "forward_mask_weight=none")
    assert field_config(same, "forward").mask_weight == 3.0
    assert (
        stage_fingerprints(Path("x"), cfg, "forward")["field"]
        != stage_fingerprints(Path("x"), same, "forward")["field"]
    )
    with pytest.raises(InputError, match="forward_mask_weight"):
        parse_override(cfg, "forward_mask_weight=-1").validate()


@pytest.mark.parametrize(
    ("assignment", "check"),
    [
        ("field.fine_steps=123", lambda c: c.field.fine_steps == 123),
        ("texels.widths=8,16", lambda c: c.texels.widths == (8, 16)),
        ("texels.lr_mlp=0.01", lambda c: c.texels.lr_mlp == 0.01),
        ("synthetic_width=none", lambda c: c.synthetic_width is None),
        ("baseline=false", lambda c: c.baseline is False),
        ("smf.max_bits=3", lambda c: c.smf.max_bits == 3),
    ],
)
def test_overrides_convert_to_the_field_type(assignment: str, check) -> None:  # type: ignore[no-untyped-def]
    assert check(parse_override(preset("tiny"), assignment))


@pytest.mark.parametrize(
    ("assignment", "message"),
    [
        ("field.nope=1", "no 'nope'"),
        ("nope=1", "no such setting"),
        ("field.fine_steps=many", "cannot read"),
        ("fine_steps", "NAME=VALUE"),
        ("smf.max_bits=9", "max_bits"),
        ("synthetic_box=tight", "synthetic_box must be one of hull, bounds, got"),
    ],
)
def test_bad_overrides_are_rejected_with_the_reason(assignment: str, message: str) -> None:
    with pytest.raises(InputError, match=message):
        parse_override(preset("tiny"), assignment)


def test_unknown_preset() -> None:
    with pytest.raises(InputError, match="tiny"):
        preset("huge")


def test_forward_scenes_get_pseudo_views_between_their_photographs() -> None:
    from nerfhub.offline.train.stages import stage_fingerprints

    cfg = preset("default")
    assert cfg.forward_pseudo_views == 32
    assert preset("paper").forward_pseudo_views == 32
    off = parse_override(cfg, "forward_pseudo_views=0")
    prints, off_prints = (
        stage_fingerprints(Path("x"), cfg, "forward"),
        stage_fingerprints(Path("x"), off, "forward"),
    )
    assert prints["field"] == off_prints["field"]  # the field is reused
    assert prints["surface"] != off_prints["surface"]  # the culling and the targets are not
    with pytest.raises(InputError, match="forward_pseudo_views"):
        parse_override(cfg, "forward_pseudo_views=-1").validate()
