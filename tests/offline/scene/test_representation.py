"""The representation's folder format, MobileNeRF export, atlas and MLP semantics."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from nerfhub.errors import InputError
from nerfhub.offline.data.dataset import Frame
from nerfhub.offline.scene.atlas import FeatureAtlas, truncate_bits
from nerfhub.offline.scene.mlp import MLPWeights, SlimmableMLP, mlp_forward, reorder_hidden
from nerfhub.offline.scene.representation import Representation, RepresentationError
from tests.offline.scenes import head_on_camera, quad, quadrant_atlas


def make_rep() -> Representation:
    master = MLPWeights.random(32, seed=1)
    frames = (
        Frame("train", 0, "train/r_0.png", head_on_camera()),
        Frame("test", 0, "test/r_0.png", head_on_camera(distance=3.0)),
    )
    return Representation(
        scene_type="synthetic",
        mesh=quad(),
        atlas=quadrant_atlas(transparent=(1, 1)),
        mlp=SlimmableMLP(master, (16, 32), {(16, 1): MLPWeights.random(16, seed=2)}),
        frames=frames,
        metadata={"preset": "test", "seed": 0},
    )


def test_folder_round_trip_is_exact(tmp_path: Path) -> None:
    rep = make_rep()
    rep.save(tmp_path / "rep")
    back = Representation.load(tmp_path / "rep")
    np.testing.assert_array_equal(back.mesh.vertices, rep.mesh.vertices)
    np.testing.assert_array_equal(back.mesh.faces, rep.mesh.faces)
    np.testing.assert_array_equal(back.atlas.feat0, rep.atlas.feat0)
    np.testing.assert_array_equal(back.atlas.feat1, rep.atlas.feat1)
    np.testing.assert_array_equal(back.mlp.master.w1, rep.mlp.master.w1)
    np.testing.assert_array_equal(back.mlp.for_variant(16, 1).w0, rep.mlp.for_variant(16, 1).w0)
    assert back.widths == (16, 32)
    assert back.frames == rep.frames
    assert back.metadata == {"preset": "test", "seed": 0}


def test_save_refuses_a_non_empty_folder_and_leaves_it_alone(tmp_path: Path) -> None:
    target = tmp_path / "rep"
    target.mkdir()
    (target / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        make_rep().save(target)
    assert [p.name for p in target.iterdir()] == ["keep.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]  # no temporary left behind


@pytest.mark.parametrize("broken", ["geometry.npz", "feat0.png", "mlp.json", "representation.json"])
def test_load_names_the_missing_or_malformed_file(tmp_path: Path, broken: str) -> None:
    make_rep().save(tmp_path / "rep")
    (tmp_path / "rep" / broken).unlink()
    with pytest.raises(RepresentationError, match=broken.replace(".", r"\.")):
        Representation.load(tmp_path / "rep")
    (tmp_path / "rep" / broken).write_bytes(b"garbage")
    with pytest.raises(RepresentationError):
        Representation.load(tmp_path / "rep")


def test_export_writes_mobilenerf_layout(tmp_path: Path) -> None:
    rep = make_rep()
    out = rep.export_mobilenerf(tmp_path / "mnerf", width=16, bits=1)
    names = sorted(p.name for p in out.iterdir())
    assert names == ["mlp.json", "shape0.obj", "shape0.pngfeat0.png", "shape0.pngfeat1.png"]
    mlp = json.loads((out / "mlp.json").read_text())
    assert mlp["obj_num"] == 1
    assert np.array(mlp["0_weights"]).shape == (11, 16)
    assert np.array(mlp["1_weights"]).shape == (16, 16)
    assert np.array(mlp["2_weights"]).shape == (16, 3)
    np.testing.assert_allclose(mlp["0_weights"], rep.mlp.for_variant(16, 1).w0, rtol=1e-6)
    feat0 = np.asarray(Image.open(out / "shape0.pngfeat0.png"))
    np.testing.assert_array_equal(feat0, truncate_bits(rep.atlas, 1).feat0)
    obj = trimesh.load(out / "shape0.obj", process=False, force="mesh")
    assert len(obj.faces) == 2
    v = rep.mesh.vertices
    np.testing.assert_allclose(obj.vertices, np.stack([v[:, 0], v[:, 2], -v[:, 1]], 1), atol=1e-6)


def test_atlas_quantization_folds_binary_alpha_into_feature_0() -> None:
    feats = np.zeros((1, 3, 8))
    feats[0, 0, 0] = 0.0  # opaque but feature 0 would quantize to 0 -> clipped to 1
    feats[0, 1, 0] = 0.5
    alpha = np.array([[True, True, False]])
    atlas = FeatureAtlas.from_float(feats, alpha)
    assert atlas.feat0[0, :, 0].tolist() == [1, 128, 0]
    np.testing.assert_array_equal(atlas.alpha, alpha)


@pytest.mark.parametrize("bits", range(1, 9))
def test_truncation_keeps_top_bits_and_opacity(bits: int) -> None:
    rng = np.random.default_rng(bits)
    atlas = FeatureAtlas.from_float(rng.random((8, 8, 8)), rng.random((8, 8)) > 0.3)
    t = truncate_bits(atlas, bits)
    np.testing.assert_array_equal(t.alpha, atlas.alpha)
    mask = (0xFF << (8 - bits)) & 0xFF
    np.testing.assert_array_equal(t.feat1, atlas.feat1 & mask)
    assert np.all((t.feat0 & ~np.uint8(mask)) == 0)
    assert len(np.unique(t.feat1)) <= 2**bits


def test_slicing_keeps_the_first_channels_and_reordering_keeps_the_function() -> None:
    mlp = MLPWeights.random(64, seed=4)
    x = np.random.default_rng(0).random((50, 11)).astype(np.float32)
    np.testing.assert_allclose(
        mlp_forward(np, reorder_hidden(mlp), x), mlp_forward(np, mlp, x), rtol=1e-5, atol=1e-6
    )
    ordered = reorder_hidden(mlp)
    norms = np.abs(ordered.w1).sum(axis=1)
    assert np.all(np.diff(norms) <= 1e-6)
    s = mlp.sliced(16)
    assert s.width == 16
    np.testing.assert_array_equal(s.w1, mlp.w1[:16, :16])
    with pytest.raises(InputError):
        mlp.sliced(65)


def test_mlp_rejects_wrong_shapes_and_nan() -> None:
    good = MLPWeights.random(16)
    with pytest.raises(InputError, match="w1"):
        MLPWeights(good.w0, good.b0, good.w1[:, :8], good.b1, good.w2, good.b2)
    bad = good.w0.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        MLPWeights(bad, good.b0, good.w1, good.b1, good.w2, good.b2)


def test_variant_selection_uses_fine_tuned_copy_only_where_present() -> None:
    rep = make_rep()
    np.testing.assert_array_equal(rep.mlp.for_variant(16, 1).w0, MLPWeights.random(16, seed=2).w0)
    np.testing.assert_array_equal(rep.mlp.for_variant(16, 2).w0, rep.mlp.master.w0[:, :16])
    with pytest.raises(InputError, match="width 48"):
        rep.mlp.for_variant(48)


def test_frames_are_filtered_by_split() -> None:
    rep = make_rep()
    assert [f.image_name for f in rep.frames_of("test")] == ["test/r_0.png"]
    with pytest.raises(InputError, match="val"):
        rep.frames_of("val")


def test_an_exported_patch_atlas_renders_as_the_representation(tmp_path: Path) -> None:
    from nerfhub.offline.render.metrics import psnr
    from nerfhub.offline.render.reference import SceneRenderer
    from nerfhub.offline.scene.mesh import Mesh
    from nerfhub.offline.train.surface import texel_atlas
    from tests.offline.encode.test_encoders import sphere_mesh

    sphere = sphere_mesh(n=6)
    tm = texel_atlas(sphere.vertices, sphere.faces, patch=3)
    rng = np.random.default_rng(4)
    atlas = FeatureAtlas.from_float(rng.random((tm.atlas_height, tm.atlas_width, 8)), tm.used)
    rep = Representation(
        scene_type="forward",  # no axis swizzle: the OBJ's vertices are the mesh's
        mesh=tm.mesh,
        atlas=atlas,
        mlp=SlimmableMLP(MLPWeights.random(16, seed=3), (16,)),
        patch=3,
    )
    out = rep.export_mobilenerf(tmp_path / "mnerf")
    obj = trimesh.load(out / "shape0.obj", process=False, force="mesh")
    uv = np.asarray(obj.visual.uv, np.float32)
    back = Mesh(np.asarray(obj.vertices, np.float32), uv, np.asarray(obj.faces, np.int32))
    feats = FeatureAtlas(
        feat0=np.asarray(Image.open(out / "shape0.pngfeat0.png")),
        feat1=np.asarray(Image.open(out / "shape0.pngfeat1.png")),
    )
    cam = head_on_camera(size=96, distance=2.5)
    want = SceneRenderer.for_variant(rep).render(cam).rgb
    got = SceneRenderer(back, feats, rep.mlp.for_variant(16, 8)).render(cam).rgb
    assert psnr(got, want) >= 45.0
