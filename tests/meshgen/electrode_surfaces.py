"""Test surfaces for the electrode tests: analytic shapes.

Not a test module (no ``test_`` prefix); imported by ``tests/meshgen/test_electrodes*.py``.
The LIDC CT thorax these tests also use is :func:`meshgen.surface.quick_body_surface`.
"""

from __future__ import annotations

import functools

import numpy as np

from meshgen.types import TriSurface


def icosphere(subdiv: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere: points (n, 3), outward faces (m, 3)."""
    t = (1 + 5**0.5) / 2
    p = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        dtype=float,
    )
    f = np.array(
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ]
    )
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    for _ in range(subdiv):
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        ue, inv = np.unique(e, axis=0, return_inverse=True)
        mid = p[ue].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = inv.reshape(3, -1).T + p.shape[0]
        p = np.vstack([p, mid])
        a, b, c = f.T
        ab, bc, ca = m.T
        f = np.concatenate(
            [
                np.stack([a, ab, ca], 1),
                np.stack([b, bc, ab], 1),
                np.stack([c, ca, bc], 1),
                np.stack([ab, bc, ca], 1),
            ]
        )
    return p, f


@functools.lru_cache(maxsize=8)
def ellipsoid_surface(axes=(0.16, 0.11, 0.22), subdiv: int = 5) -> TriSurface:
    """An ellipsoid thorax stand-in, metres, centred at the origin."""
    p, f = icosphere(subdiv)
    return TriSurface(p * np.asarray(axes), f, name="ellipsoid")


def elliptic_cylinder_surface(a=0.15, b=0.10, height=0.3, n_theta=180, n_z=60) -> TriSurface:
    """Closed elliptic cylinder (flat caps), z from -height/2 to height/2, metres."""
    th = 2 * np.pi * np.arange(n_theta) / n_theta
    z = np.linspace(-height / 2, height / 2, n_z + 1)
    T, Z = np.meshgrid(th, z, indexing="ij")
    # Staggered rows make the side triangles irregular rather than all alike.
    T = T + (np.arange(n_z + 1) % 2)[None, :] * np.pi / n_theta
    side = np.stack([a * np.cos(T), b * np.sin(T), Z], -1).reshape(-1, 3)
    idx = np.arange(n_theta * (n_z + 1)).reshape(n_theta, n_z + 1)
    i0, i1 = idx, np.roll(idx, -1, axis=0)
    q = np.stack([i0[:, :-1], i1[:, :-1], i1[:, 1:], i0[:, 1:]], -1).reshape(-1, 4)
    faces = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    nb = side.shape[0]
    pts = np.vstack([side, [[0, 0, -height / 2]], [[0, 0, height / 2]]])
    bot, top = idx[:, 0], idx[:, -1]
    fb = np.stack([np.full(n_theta, nb), np.roll(bot, -1), bot], 1)
    ft = np.stack([np.full(n_theta, nb + 1), top, np.roll(top, -1)], 1)
    return TriSurface(pts, np.vstack([faces, fb, ft]), name="elliptic_cylinder")


def two_ellipsoids() -> TriSurface:
    """Two disjoint ellipsoids side by side: any plane through z = 0 cuts two loops."""
    e = ellipsoid_surface(subdiv=3)
    p2 = e.points + np.array([0.4, 0.0, 0.0])
    return TriSurface(np.vstack([e.points, p2]), np.vstack([e.faces, e.faces + len(e.points)]))


def is_closed_oriented(surface: TriSurface) -> bool:
    """Every directed edge once and its reverse present: closed, consistently oriented."""
    f = surface.faces
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = surface.points.shape[0]
    key = half[:, 0] * n + half[:, 1]
    rev = half[:, 1] * n + half[:, 0]
    return bool(np.unique(key).size == key.size and np.isin(rev, key).all())
