"""The built-in procedural scene: a small synthetic 360° scene rendered exactly by our code.

It is written in the Blender / NeRF-synthetic layout (``transforms_{train,val,test}.json``
plus RGBA PNGs) and used by the unit tests, the tiny training preset and the demo, so that
nothing in nerfhub needs a download to run end to end.

The scene (world +Z up, like Blender; everything inside the ball of radius 1.3 around the
origin, hence inside the frame of every camera at the default radius):

* ``ground`` — a flat disk at z = -0.5 of radius 1.05 with concentric beige rings; diffuse.
* ``sphere`` — radius 0.45 centred just below the origin, an orange / cream checker in
  longitude-latitude, diffuse plus a white Blinn-Phong highlight from the world light, so
  its colour depends on the view direction (the only view-dependent object).
* ``cube`` — a 0.5-wide cube turned 30° about Z, a green / white checker on each face.
* ``pole`` — a THIN vertical cylinder of radius 0.03 (about two pixels at 100×100).
* ``flag`` — a THIN plate 0.02 thick hanging from the pole top, red / white stripes.

Lighting is one directional world light with hard shadows, plus an ambient term; colours
are in [0, 1] by construction (albedo × (ambient + diffuse) + specular never exceeds 1).
The background is transparent. Each pixel averages an s×s regular grid of subpixel rays;
the PNGs hold straight (unassociated) colour with the coverage in alpha, as Blender's do.
Cameras follow ``offline/data/camera.py`` (OpenGL axes, pixel centres at +0.5).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.atomic import atomic_directory, atomic_write_bytes
from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.data.images import encode_png

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
ProgressCallback = Callable[[int, int], None]

#: Horizontal field of view of every camera, radians (the NeRF-synthetic "lego" value).
CAMERA_ANGLE_X = 0.6911112070083618
#: Camera elevations above the XY plane, degrees (upper hemisphere only).
ELEVATION_RANGE_DEG = (10.0, 60.0)
#: Unit vector from every surface point towards the directional world light.
LIGHT_DIRECTION: FloatArray = np.array([0.5, -0.35, 0.8]) / np.linalg.norm([0.5, -0.35, 0.8])
LIGHT_DIRECTION.setflags(write=False)
#: Fraction of the albedo lit even in shadow; the rest scales with max(0, n·l).
AMBIENT = 0.25
#: Object id of a ray that hits nothing.
MISS = -1

_SPLITS = ("train", "val", "test")
#: Per split (azimuth phase in radians, fractional offset along the elevation band), so the
#: three camera sets are distinct and deterministic.
_SPLIT_SPIRALS = {"train": (0.0, 0.5), "val": (1.0, 0.3), "test": (2.1, 0.7)}
_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))
_EPS_T = 1e-9  # smallest ray parameter that counts as a hit
_EPS_SHADOW = 1e-6  # shadow-ray origin offset along the normal, world units
_MAX_RAYS_PER_BAND = 1 << 18  # bounds memory for large images / supersampling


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


# -- geometry ---------------------------------------------------------------------------
# Every shape's ``intersect(origins, dirs)`` takes (N, 3) ray origins and unit directions
# and returns (t, normals): the nearest hit distance (inf where none) and the outward unit
# normal there (N, 3). Rays are assumed to start outside the (closed) shapes.


def _rot_z(degrees: float) -> FloatArray:
    """3×3 rotation about world +Z; its columns are the rotated local axes."""
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Sphere:
    """A solid sphere."""

    center: tuple[float, float, float]
    radius: float

    def intersect(self, origins: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray]:
        c = np.asarray(self.center)
        oc = origins - c
        b = np.einsum("ij,ij->i", oc, dirs)
        disc = b * b - (np.einsum("ij,ij->i", oc, oc) - self.radius**2)
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        t = np.where((disc >= 0.0) & (t > _EPS_T), t, np.inf)
        normals = (origins + np.where(np.isfinite(t), t, 0.0)[:, None] * dirs - c) / self.radius
        return t, normals

    def bounds(self) -> tuple[FloatArray, float]:
        """A bounding sphere (centre, radius)."""
        return np.asarray(self.center, dtype=np.float64), self.radius


@dataclass(frozen=True)
class Disk:
    """A flat, zero-thickness disk in the horizontal plane ``z = height`` (two-sided)."""

    center_xy: tuple[float, float]
    height: float
    radius: float

    def intersect(self, origins: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray]:
        dz = dirs[:, 2]
        safe = np.where(dz == 0.0, 1.0, dz)
        t = np.where(dz == 0.0, np.inf, (self.height - origins[:, 2]) / safe)
        tt = np.where(np.isfinite(t), t, 0.0)
        x = origins[:, 0] + tt * dirs[:, 0] - self.center_xy[0]
        y = origins[:, 1] + tt * dirs[:, 1] - self.center_xy[1]
        t = np.where((t > _EPS_T) & (x * x + y * y <= self.radius**2), t, np.inf)
        normals = np.zeros_like(origins)
        normals[:, 2] = 1.0
        return t, normals

    def bounds(self) -> tuple[FloatArray, float]:
        """A bounding sphere (centre, radius)."""
        return np.array([*self.center_xy, self.height]), self.radius


@dataclass(frozen=True)
class OrientedBox:
    """A box of half-extents ``half`` centred at ``center``, turned ``yaw_deg`` about Z."""

    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw_deg: float = 0.0

    @property
    def rotation(self) -> FloatArray:
        return _rot_z(self.yaw_deg)

    def to_local(self, points: FloatArray) -> FloatArray:
        """World points in the box frame (origin at the centre, axes along the edges)."""
        local: FloatArray = (points - np.asarray(self.center)) @ self.rotation
        return local

    def intersect(self, origins: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray]:
        rot = self.rotation
        o = self.to_local(origins)
        d = dirs @ rot
        d = np.where(d == 0.0, 1e-30, d)
        h = np.asarray(self.half)
        t0, t1 = (-h - o) / d, (h - o) / d
        t_near, t_far = np.minimum(t0, t1), np.maximum(t0, t1)
        axis = np.argmax(t_near, axis=1)
        rows = np.arange(len(origins))
        t_enter, t_exit = t_near[rows, axis], np.min(t_far, axis=1)
        t = np.where((t_enter <= t_exit) & (t_enter > _EPS_T), t_enter, np.inf)
        n_local = np.zeros_like(origins)
        n_local[rows, axis] = -np.sign(d[rows, axis])
        return t, n_local @ rot.T

    def bounds(self) -> tuple[FloatArray, float]:
        """A bounding sphere (centre, radius)."""
        return np.asarray(self.center, dtype=np.float64), float(np.linalg.norm(self.half))


@dataclass(frozen=True)
class VerticalCylinder:
    """A capped cylinder with a vertical axis through ``center_xy``, from z0 up to z1."""

    center_xy: tuple[float, float]
    radius: float
    z0: float
    z1: float

    def intersect(self, origins: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray]:
        ox = origins[:, 0] - self.center_xy[0]
        oy = origins[:, 1] - self.center_xy[1]
        dx, dy, dz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
        a = dx * dx + dy * dy
        b = ox * dx + oy * dy
        disc = b * b - a * (ox * ox + oy * oy - self.radius**2)
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / np.where(a > 1e-18, a, 1.0)
        z_side = origins[:, 2] + t_side * dz
        ok = (a > 1e-18) & (disc >= 0.0) & (t_side > _EPS_T)
        ok &= (z_side >= self.z0) & (z_side <= self.z1)
        t_at = np.where(ok, t_side, 0.0)
        n_side = np.stack([ox + t_at * dx, oy + t_at * dy, np.zeros_like(ox)], axis=1)
        n_side = np.where(ok[:, None], n_side / self.radius, 0.0)
        t_side = np.where(ok, t_side, np.inf)

        t, normals = t_side, n_side
        for z_cap, n_z in ((self.z1, 1.0), (self.z0, -1.0)):
            cap = Disk(self.center_xy, z_cap, self.radius)
            t_cap, _ = cap.intersect(origins, dirs)
            closer = t_cap < t
            t = np.where(closer, t_cap, t)
            normals = np.where(closer[:, None], np.array([0.0, 0.0, n_z]), normals)
        return t, normals

    def bounds(self) -> tuple[FloatArray, float]:
        """A bounding sphere (centre, radius)."""
        half_height = 0.5 * (self.z1 - self.z0)
        centre = np.array([*self.center_xy, 0.5 * (self.z0 + self.z1)])
        return centre, math.hypot(half_height, self.radius)


Shape = Sphere | Disk | OrientedBox | VerticalCylinder
Texture = Callable[[FloatArray], FloatArray]


# -- textures (world points (N, 3) -> albedo (N, 3), every channel <= 1 - specular) --------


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


# -- tracing and shading ----------------------------------------------------------------


@dataclass(frozen=True)
class RayHits:
    """Nearest hits of N rays: distance (inf = miss), unit normal and object id (MISS)."""

    t: FloatArray
    normals: FloatArray
    object_ids: IntArray

    @property
    def hit(self) -> NDArray[np.bool_]:
        hit: NDArray[np.bool_] = self.object_ids != MISS
        return hit


def _bound_candidates(shape: Shape, origins: FloatArray, dirs: FloatArray) -> IntArray:
    """Indices of the rays that meet the shape's bounding sphere in front of their origin."""
    centre, radius = shape.bounds()
    oc = origins - centre
    b = np.einsum("ij,ij->i", oc, dirs)
    disc = b * b - (np.einsum("ij,ij->i", oc, oc) - radius * radius)
    return np.flatnonzero((disc >= 0.0) & (np.sqrt(np.maximum(disc, 0.0)) > b))


def trace_rays(origins: FloatArray, dirs: FloatArray) -> RayHits:
    """Nearest hit among all scene objects for (N, 3) origins and unit directions."""
    n = len(origins)
    t_best = np.full(n, np.inf)
    normals = np.zeros((n, 3))
    ids = np.full(n, MISS, dtype=np.int64)
    for i, obj in enumerate(SCENE_OBJECTS):
        idx = _bound_candidates(obj.shape, origins, dirs)
        if idx.size == 0:
            continue
        t, nrm = obj.shape.intersect(origins[idx], dirs[idx])
        closer = t < t_best[idx]
        sel = idx[closer]
        t_best[sel] = t[closer]
        normals[sel] = nrm[closer]
        ids[sel] = i
    return RayHits(t_best, normals, ids)


def _in_shadow(points: FloatArray) -> NDArray[np.bool_]:
    """Whether anything blocks the light from each (already offset) point."""
    dirs = np.broadcast_to(LIGHT_DIRECTION, points.shape)
    return trace_rays(points, np.ascontiguousarray(dirs)).hit


def shade(
    points: FloatArray, normals: FloatArray, object_ids: IntArray, ray_dirs: FloatArray
) -> FloatArray:
    """Straight RGB in [0, 1] of surface points hit by rays travelling along ``ray_dirs``.

    Albedo × (AMBIENT + (1 - AMBIENT) × lit × max(0, n·l)) plus, for specular objects,
    ``specular × lit × max(0, n·h)^shininess`` with h the Blinn half vector between the
    light and the viewer. ``lit`` is 0 where another object shadows the point.
    """
    n = np.where(np.einsum("ij,ij->i", normals, ray_dirs)[:, None] > 0.0, -normals, normals)
    n_dot_l = n @ LIGHT_DIRECTION
    lit = (n_dot_l > 0.0) & ~_in_shadow(points + _EPS_SHADOW * n)
    diffuse = np.where(lit, n_dot_l, 0.0)
    half = LIGHT_DIRECTION - ray_dirs
    half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-12)
    n_dot_h = np.maximum(np.einsum("ij,ij->i", n, half), 0.0)
    rgb = np.zeros_like(points)
    for i, obj in enumerate(SCENE_OBJECTS):
        sel = object_ids == i
        if not np.any(sel):
            continue
        albedo = obj.texture(points[sel])
        col = albedo * (AMBIENT + (1.0 - AMBIENT) * diffuse[sel])[:, None]
        if obj.specular > 0.0:
            spec = np.where(lit[sel], obj.specular * n_dot_h[sel] ** obj.shininess, 0.0)
            col = col + spec[:, None]
        rgb[sel] = col
    return np.clip(rgb, 0.0, 1.0)


def radiance(origins: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Straight RGB (N, 3) and coverage alpha (N,) of single rays (background: 0, 0)."""
    hits = trace_rays(origins, dirs)
    rgb = np.zeros_like(origins)
    sel = hits.hit
    if np.any(sel):
        points = origins[sel] + hits.t[sel, None] * dirs[sel]
        rgb[sel] = shade(points, hits.normals[sel], hits.object_ids[sel], dirs[sel])
    return rgb, sel.astype(np.float64)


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
    for split in _SPLITS:
        phase, offset = _SPLIT_SPIRALS[split]
        eyes = spiral_eyes(config.count(split), config.radius, phase, offset)
        cams[split] = [builtin_camera(look_at(eye, np.zeros(3)), config.size) for eye in eyes]
    return cams


# -- rendering --------------------------------------------------------------------------


def subpixel_directions(camera: Camera, s: int, row0: int, row1: int) -> FloatArray:
    """Unit world directions of the s×s subpixel centres of pixel rows [row0, row1).

    Shape ((row1-row0)·s, W·s, 3). Subpixel (k, l) of pixel (i, j) goes through
    (i + (k + 0.5)/s, j + (l + 0.5)/s), so s = 1 is ``camera.pixel_directions()``.
    """
    u = (np.arange(camera.width * s, dtype=np.float64) + 0.5) / s
    v = (np.arange(row0 * s, row1 * s, dtype=np.float64) + 0.5) / s
    i, j = np.meshgrid(u, v, indexing="xy")
    d_cam = np.stack(
        [(i - camera.cx) / camera.fx, -(j - camera.cy) / camera.fy, -np.ones_like(i)], axis=-1
    )
    d_world = d_cam @ camera.c2w[:3, :3].T
    unit: FloatArray = d_world / np.linalg.norm(d_world, axis=-1, keepdims=True)
    return unit


def render_view(camera: Camera, config: BuiltinSceneConfig) -> NDArray[np.float32]:
    """Straight RGBA float32 (H, W, 4) of the scene seen by ``camera``.

    Only ``config.supersample`` is used (the camera gives the size). Colour is the
    premultiplied subpixel average divided by alpha, 0 where alpha is 0.
    """
    s = config.supersample
    w, h = camera.width, camera.height
    rows_per_band = max(1, _MAX_RAYS_PER_BAND // (w * s * s))
    out = np.zeros((h, w, 4), dtype=np.float32)
    origin = camera.origin
    for row0 in range(0, h, rows_per_band):
        row1 = min(h, row0 + rows_per_band)
        dirs = subpixel_directions(camera, s, row0, row1).reshape(-1, 3)
        origins = np.ascontiguousarray(np.broadcast_to(origin, dirs.shape))
        rgb, alpha = radiance(origins, dirs)
        premult = np.concatenate([rgb * alpha[:, None], alpha[:, None]], axis=1)
        band = premult.reshape(row1 - row0, s, w, s, 4).mean(axis=(1, 3))
        a = band[..., 3:]
        straight = np.where(a > 0.0, band[..., :3] / np.where(a > 0.0, a, 1.0), 0.0)
        out[row0:row1, :, :3] = np.clip(straight, 0.0, 1.0)
        out[row0:row1, :, 3] = a[..., 0]
    return out


# -- writing the dataset ----------------------------------------------------------------


def _json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, indent=4) + "\n").encode("utf-8")


def _transforms(cameras: list[Camera], split: str) -> dict[str, Any]:
    frames = [
        {"file_path": f"./{split}/r_{i}", "rotation": 0.0, "transform_matrix": cam.c2w.tolist()}
        for i, cam in enumerate(cameras)
    ]
    return {"camera_angle_x": CAMERA_ANGLE_X, "frames": frames}


def scene_description(config: BuiltinSceneConfig) -> dict[str, Any]:
    """The ``builtin.json`` record: generator, config and the objects in words."""
    return {
        "generator": "nerfhub builtin",
        "config": asdict(config),
        "camera_angle_x": CAMERA_ANGLE_X,
        "elevation_range_deg": list(ELEVATION_RANGE_DEG),
        "light_direction": LIGHT_DIRECTION.tolist(),
        "objects": [{"name": o.name, "description": o.description} for o in SCENE_OBJECTS],
    }


def write_builtin_scene(
    out_dir: Path | str,
    config: BuiltinSceneConfig | None = None,
    progress: ProgressCallback | None = None,
) -> Path:
    """Render the scene into ``out_dir`` in the Blender layout, all or nothing.

    Writes ``transforms_{train,val,test}.json``, ``{split}/r_{i}.png`` (RGBA8) and
    ``builtin.json``. ``config`` defaults to ``BuiltinSceneConfig()``. ``progress``, if
    given, is called as ``progress(done, total)`` with done = 0 first and after each view.
    An existing non-empty ``out_dir`` is an ``InputError``; on any failure or interrupt
    nothing is left behind. Returns ``out_dir``.
    """
    config = BuiltinSceneConfig() if config is None else config
    out_dir = Path(out_dir)
    cameras = builtin_cameras(config)
    total = sum(len(c) for c in cameras.values())
    done = 0
    with atomic_directory(out_dir) as tmp:
        if progress is not None:
            progress(done, total)
        for split in _SPLITS:
            for i, cam in enumerate(cameras[split]):
                atomic_write_bytes(tmp / split / f"r_{i}.png", encode_png(render_view(cam, config)))
                done += 1
                if progress is not None:
                    progress(done, total)
            atomic_write_bytes(
                tmp / f"transforms_{split}.json", _json_bytes(_transforms(cameras[split], split))
            )
        atomic_write_bytes(tmp / "builtin.json", _json_bytes(scene_description(config)))
    return out_dir
