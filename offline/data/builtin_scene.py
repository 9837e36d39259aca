"""The built-in procedural scene: what it holds, how it is lit and where its cameras are.

A small synthetic 360° scene (world +Z up, like Blender; everything inside the ball of
radius 1.3 around the origin, hence inside the frame of every camera at the default
radius):

* ``ground`` — a flat disk at z = -0.5 of radius 1.05 with concentric beige rings; diffuse.
* ``sphere`` — radius 0.45 centred just below the origin, an orange / cream checker in
  longitude-latitude, diffuse plus a white Blinn-Phong highlight from the world light, so
  its colour depends on the view direction (the only view-dependent object).
* ``cube`` — a 0.5-wide cube turned 30° about Z, a green / white checker on each face.
* ``pole`` — a THIN vertical cylinder of radius 0.03 (about two pixels at 100×100).
* ``flag`` — a THIN plate 0.02 thick hanging from the pole top, red / white stripes.

Lighting is one directional world light with hard shadows, plus an ambient term; colours
are in [0, 1] by construction (albedo × (ambient + diffuse) + specular never exceeds 1).
The cameras of every split lie on golden-angle spirals over the upper hemisphere and look
at the origin; they follow ``offline/data/camera.py`` (OpenGL axes, pixel centres at +0.5).
``BuiltinSceneConfig`` chooses the image size, the view counts, the supersampling and the
camera distance. Tracing and shading are ``offline/data/builtin_render.py``; writing the
dataset is ``offline/data/builtin.py``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.data.shapes import (
    Disk,
    FloatArray,
    OrientedBox,
    Shape,
    Sphere,
    VerticalCylinder,
)

#: Horizontal field of view of every camera, radians (the NeRF-synthetic "lego" value).
CAMERA_ANGLE_X = 0.6911112070083618
#: Camera elevations above the XY plane, degrees (upper hemisphere only).
ELEVATION_RANGE_DEG = (10.0, 60.0)
#: Unit vector from every surface point towards the directional world light.
LIGHT_DIRECTION: FloatArray = np.array([0.5, -0.35, 0.8]) / np.linalg.norm([0.5, -0.35, 0.8])
LIGHT_DIRECTION.setflags(write=False)
#: Fraction of the albedo lit even in shadow; the rest scales with max(0, n·l).
AMBIENT = 0.25

#: The splits, in the order they are written.
SPLITS = ("train", "val", "test")
#: Per split (azimuth phase in radians, fractional offset along the elevation band), so the
#: three camera sets are distinct and deterministic.
_SPLIT_SPIRALS = {"train": (0.0, 0.5), "val": (1.0, 0.3), "test": (2.1, 0.7)}
_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


# -- configuration ----------------------------------------------------------------------


def _checked_int(name: str, value: object, lo: int, hi: int) -> int:
    """``value`` as an int if it is an integer in [lo, hi], else an ``InputError``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InputError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= int(value) <= hi:
        raise InputError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


@dataclass(frozen=True)
class BuiltinSceneConfig:
    """What to render of the built-in scene. Validated at construction (``InputError``)."""

    #: Image width and height in pixels (square images), 8 to 2048.
    size: int = 100
    #: Number of training views, 1 to 1000.
    n_train: int = 40
    #: Number of validation views, 1 to 1000.
    n_val: int = 8
    #: Number of test views, 1 to 1000.
    n_test: int = 8
    #: Anti-aliasing: each pixel averages a ``supersample``² regular subpixel grid, 1 to 8.
    supersample: int = 3
    #: Distance of every camera from the origin (world units), 2.5 to 100. Below about 3.8
    #: parts of the scene may leave the frame.
    radius: float = 4.0

    def __post_init__(self) -> None:
        limits = {"size": (8, 2048), "supersample": (1, 8)}
        for name in ("size", "n_train", "n_val", "n_test", "supersample"):
            lo, hi = limits.get(name, (1, 1000))
            object.__setattr__(self, name, _checked_int(name, getattr(self, name), lo, hi))
        radius = self.radius
        if isinstance(radius, bool) or not isinstance(radius, int | float | np.number):
            raise InputError(f"radius must be a number in [2.5, 100], got {radius!r}")
        if not (math.isfinite(radius) and 2.5 <= radius <= 100.0):
            raise InputError(f"radius must be a number in [2.5, 100], got {radius!r}")
        object.__setattr__(self, "radius", float(radius))

    def count(self, split: str) -> int:
        """Number of views of one split."""
        return {"train": self.n_train, "val": self.n_val, "test": self.n_test}[split]


# -- textures (world points (N, 3) -> albedo (N, 3), every channel <= 1 - specular) --------

Texture = Callable[[FloatArray], FloatArray]


def _two_tone(mask: NDArray[np.bool_], a: tuple[float, ...], b: tuple[float, ...]) -> FloatArray:
    return np.where(mask[:, None], np.asarray(a), np.asarray(b))


def _parity(*cells: FloatArray) -> NDArray[np.bool_]:
    total = np.sum(np.floor(np.stack(cells)), axis=0).astype(np.int64)
    even: NDArray[np.bool_] = (total % 2) == 0
    return even


_SPHERE = Sphere(center=(0.0, 0.0, -0.05), radius=0.45)
_CUBE = OrientedBox(center=(0.7, -0.4, -0.25), half=(0.25, 0.25, 0.25), yaw_deg=30.0)
_GROUND = Disk(center_xy=(0.0, 0.0), height=-0.5, radius=1.05)
_POLE = VerticalCylinder(center_xy=(-0.55, 0.55), radius=0.03, z0=-0.5, z1=0.75)
_FLAG = OrientedBox(center=(-0.32, 0.55, 0.585), half=(0.2, 0.01, 0.135))


def sphere_texture(points: FloatArray) -> FloatArray:
    """12 × 6 longitude-latitude checker, orange and cream."""
    p = (points - np.asarray(_SPHERE.center)) / _SPHERE.radius
    lon = np.arctan2(p[:, 1], p[:, 0])
    lat = np.arcsin(np.clip(p[:, 2], -1.0, 1.0))
    even = _parity((lon + math.pi) / (2 * math.pi) * 12, (lat + math.pi / 2) / math.pi * 6)
    return _two_tone(even, (0.65, 0.33, 0.08), (0.62, 0.60, 0.52))


def cube_texture(points: FloatArray) -> FloatArray:
    """4 × 4 checker on every face, dark green and off-white."""
    q = _CUBE.to_local(points) / np.asarray(_CUBE.half)  # in [-1, 1]^3
    normal_axis = np.argmax(np.abs(q), axis=1)
    cells = np.floor((np.clip(q, -1.0, 1.0 - 1e-12) + 1.0) * 2.0)  # 0..3 per axis
    cells[np.arange(len(q)), normal_axis] = 0.0  # only the two in-face axes count
    even = (np.sum(cells, axis=1).astype(np.int64) % 2) == 0
    return _two_tone(even, (0.12, 0.45, 0.22), (0.85, 0.85, 0.80))


def ground_texture(points: FloatArray) -> FloatArray:
    """Concentric rings 0.15 wide, two beige greys."""
    r = np.hypot(points[:, 0] - _GROUND.center_xy[0], points[:, 1] - _GROUND.center_xy[1])
    return _two_tone(_parity(r / 0.15), (0.52, 0.48, 0.42), (0.36, 0.34, 0.31))


def pole_texture(points: FloatArray) -> FloatArray:
    """Plain light grey."""
    return np.broadcast_to(np.array([0.78, 0.78, 0.80]), points.shape).copy()


def flag_texture(points: FloatArray) -> FloatArray:
    """Four horizontal stripes, red and white."""
    z = (points[:, 2] - (_FLAG.center[2] - _FLAG.half[2])) / (2 * _FLAG.half[2]) * 4
    return _two_tone(_parity(z), (0.80, 0.12, 0.10), (0.92, 0.92, 0.90))


@dataclass(frozen=True)
class SceneObject:
    """One object of the scene: its shape, its texture and its (white) specular lobe."""

    name: str
    description: str
    shape: Shape = field(repr=False)
    texture: Texture = field(repr=False)
    #: Blinn-Phong weight (0: purely diffuse) and exponent.
    specular: float = 0.0
    shininess: float = 1.0


#: The objects, in object-id order.
SCENE_OBJECTS: tuple[SceneObject, ...] = (
    SceneObject(
        "ground",
        "flat disk z=-0.5, radius 1.05, concentric beige rings, diffuse",
        _GROUND,
        ground_texture,
    ),
    SceneObject(
        "sphere",
        "sphere r=0.45 at (0,0,-0.05), orange/cream lon-lat checker, "
        "diffuse + white Blinn-Phong highlight (view-dependent)",
        _SPHERE,
        sphere_texture,
        specular=0.35,
        shininess=40.0,
    ),
    SceneObject(
        "cube",
        "cube 0.5 wide at (0.7,-0.4,-0.25) turned 30 deg about Z, green/white 4x4 checker, diffuse",
        _CUBE,
        cube_texture,
    ),
    SceneObject(
        "pole",
        "thin vertical cylinder r=0.03 at (-0.55,0.55) from z=-0.5 to 0.75, light grey, diffuse",
        _POLE,
        pole_texture,
    ),
    SceneObject(
        "flag",
        "thin plate 0.40 x 0.02 x 0.27 hanging from the pole top, red/white stripes, diffuse",
        _FLAG,
        flag_texture,
    ),
)
OBJECT_IDS: dict[str, int] = {obj.name: i for i, obj in enumerate(SCENE_OBJECTS)}


# -- cameras ----------------------------------------------------------------------------


def builtin_camera(c2w: FloatArray, size: int) -> Camera:
    """A square camera with the scene's field of view (CAMERA_ANGLE_X) and pose ``c2w``."""
    focal = 0.5 * size / math.tan(0.5 * CAMERA_ANGLE_X)
    return Camera(size, size, focal, focal, size / 2.0, size / 2.0, c2w)


def spiral_eyes(n: int, radius: float, phase: float, offset: float) -> FloatArray:
    """``n`` camera centres on a golden-angle spiral over the elevation band, shape (n, 3).

    Elevation is uniform in area (uniform in sin) over ELEVATION_RANGE_DEG, azimuth steps by
    the golden angle from ``phase``; ``offset`` in [0, 1) shifts the samples along the band.
    """
    s0, s1 = (math.sin(math.radians(e)) for e in ELEVATION_RANGE_DEG)
    u = (np.arange(n) + offset) / n
    elev = np.arcsin(s0 + u * (s1 - s0))
    azim = phase + np.arange(n) * _GOLDEN_ANGLE
    return radius * np.stack(
        [np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)], axis=1
    )


def builtin_cameras(config: BuiltinSceneConfig) -> dict[str, list[Camera]]:
    """The deterministic cameras of every split, all looking at the origin with +Z up."""
    cams: dict[str, list[Camera]] = {}
    for split in SPLITS:
        phase, offset = _SPLIT_SPIRALS[split]
        eyes = spiral_eyes(config.count(split), config.radius, phase, offset)
        cams[split] = [builtin_camera(look_at(eye, np.zeros(3)), config.size) for eye in eyes]
    return cams
