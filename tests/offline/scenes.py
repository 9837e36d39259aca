"""Small hand-checkable scenes for the renderer tests."""

from __future__ import annotations

import numpy as np

from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.mlp import MLPWeights

SIZE = 16


def head_on_camera(size: int = SIZE, distance: float = 2.0) -> Camera:
    """Camera on +Z looking at the origin, +Y up; the square [-1, 1]² at z = 0 spans pixels
    4..12 of a 16-pixel image (focal 8 px at distance 2)."""
    f = size / 2.0
    return Camera(
        size,
        size,
        f,
        f,
        size / 2,
        size / 2,
        look_at(np.array([0.0, 0.0, distance]), np.zeros(3), np.array([0.0, 1.0, 0.0])),
    )


def quad(z: float = 0.0, half: float = 1.0, shift: tuple[float, float] = (0.0, 0.0)) -> Mesh:
    """The square [-half, half]² (+shift) at height z, UVs covering the whole atlas."""
    sx, sy = shift
    v = np.array(
        [
            [-half + sx, -half + sy, z],
            [half + sx, -half + sy, z],
            [half + sx, half + sy, z],
            [-half + sx, half + sy, z],
        ],
        np.float32,
    )
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    return Mesh(v, uv, np.array([[0, 1, 2], [0, 2, 3]]))


def merge(*meshes: Mesh) -> Mesh:
    verts, uvs, faces, base = [], [], [], 0
    for m in meshes:
        verts.append(m.vertices)
        uvs.append(m.uvs)
        faces.append(m.faces + base)
        base += m.n_vertices
    return Mesh(np.concatenate(verts), np.concatenate(uvs), np.concatenate(faces))


def quadrant_atlas(transparent: tuple[int, int] | None = None) -> FeatureAtlas:
    """2×2 texels with distinct features: texel (r, c) has feature k = (10 + 40r + 80c + 7k)."""
    f = np.zeros((2, 2, 8), np.uint8)
    for r in range(2):
        for c in range(2):
            f[r, c] = [10 + 40 * r + 80 * c + 7 * k for k in range(8)]
    if transparent is not None:
        f[transparent][0] = 0
    return FeatureAtlas(feat0=f[..., :4].copy(), feat1=f[..., 4:].copy())


def linear_mlp(width: int = 16) -> MLPWeights:
    """A network simple enough to compute by hand: channel k of both hidden layers passes
    input k through (identity weights, inputs are ≥ 0 so ReLU is a no-op for features), and
    output c = sigmoid(feature c)."""
    w0 = np.zeros((11, width), np.float32)
    w1 = np.zeros((width, width), np.float32)
    w2 = np.zeros((width, 3), np.float32)
    for k in range(3):
        w0[k, k] = 1.0
        w1[k, k] = 1.0
        w2[k, k] = 1.0
    z = np.zeros
    return MLPWeights(w0, z(width, np.float32), w1, z(width, np.float32), w2, z(3, np.float32))


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))
