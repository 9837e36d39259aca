"""Scene spaces: box and NDC maps, and rays mapped into them."""

from __future__ import annotations

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.train.space import SceneSpace, space_for


def test_box_space_is_the_identity_and_unit_maps_the_bounds() -> None:
    s = SceneSpace.box(1.5)
    p = np.array([[0.3, -1.2, 0.9]])
    np.testing.assert_array_equal(s.to_world(s.to_space(p)), p)
    np.testing.assert_allclose(s.to_unit(np.array([[-1.5, 0.0, 1.5]])), [[0.0, 0.5, 1.0]])
    np.testing.assert_allclose(s.from_unit(s.to_unit(p)), p)


def test_ndc_round_trips_and_sends_the_near_plane_to_minus_one() -> None:
    s = SceneSpace.ndc(fx=100.0, fy=100.0, width=120.0, height=90.0)
    p = np.array([[0.2, -0.1, -1.5], [1.0, 0.5, -4.0]])
    np.testing.assert_allclose(s.to_world(s.to_space(p)), p, rtol=1e-9)
    assert s.to_space(np.array([[0.0, 0.0, -1.0]]))[0, 2] == pytest.approx(-1.0)


@pytest.mark.parametrize("kind", ["box", "ndc"])
def test_world_ray_points_lie_on_the_space_ray(kind: str) -> None:
    s = SceneSpace.box(1.5) if kind == "box" else SceneSpace.ndc(80.0, 80.0, 100.0, 80.0)
    o = np.array([[0.1, 0.05, 0.2 if kind == "ndc" else 3.0]])
    d = np.array([[0.05, -0.02, -1.0]])
    d /= np.linalg.norm(d)
    o_s, d_s, t0, t1 = s.rays_to_space(o, d)
    assert t0[0] < t1[0]
    for t_world in (1.5, 2.5, 4.0):
        q = s.to_space(o + t_world * d)[0]
        # q = o_s + t d_s for some t: the residual orthogonal to d_s is zero
        r = q - o_s[0]
        residual = r - (r @ d_s[0]) / (d_s[0] @ d_s[0]) * d_s[0]
        assert np.linalg.norm(residual) < 1e-9


def test_rays_missing_the_box_have_an_empty_interval() -> None:
    s = SceneSpace.box(1.0)
    _, _, t0, t1 = s.rays_to_space(np.array([[5.0, 5.0, 5.0]]), np.array([[1.0, 0.0, 0.0]]))
    assert t0[0] >= t1[0]


def test_json_round_trip_and_scene_types() -> None:
    s = SceneSpace.ndc(10.0, 11.0, 20.0, 15.0)
    assert SceneSpace.from_json(s.to_json()) == s
    assert space_for("synthetic", 1, 1, 1, 1).kind == "box"
    assert space_for("forward", 1, 1, 2, 2).kind == "ndc"
    with pytest.raises(InputError):
        space_for("weird", 1, 1, 1, 1)
