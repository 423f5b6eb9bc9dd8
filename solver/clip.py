"""Clipping tetrahedra to the standard simplex, exactly, in barycentric coordinates.

A tetrahedron is given by the barycentric coordinates ``lambda`` (4 per vertex) of its
vertices with respect to another tetrahedron; the part inside is where all four
coordinates are non-negative.  Cutting by one plane ``lambda_i >= 0`` leaves a
tetrahedron (one vertex inside) or a wedge, split into three tetrahedra (two or three
inside); the volume share of every piece has a closed form in the plane values, and the
last plane needs no pieces at all (:func:`positive_fraction`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["clipped_fractions", "positive_fraction"]


def positive_fraction(f: np.ndarray) -> np.ndarray:
    """Volume fraction of a tetrahedron where an affine function is non-negative.

    Parameters
    ----------
    f : ndarray of shape (n, 4)
        Values of the affine function at the four vertices.

    Returns
    -------
    ndarray of shape (n,)

    Examples
    --------
    >>> positive_fraction(np.array([[1.0, -1, -1, -1], [1, 1, -1, -1], [1, 1, 1, 1]])).tolist()
    [0.125, 0.5, 1.0]
    """
    s = -np.sort(-f, axis=1)  # descending: s0 >= s1 >= s2 >= s3
    n_in = (s >= 0).sum(axis=1)
    out = np.where(n_in == 4, 1.0, 0.0)
    # each formula on its own rows only (a third of the arithmetic of all three on all
    # rows, and no divisions by the zeros of the other cases)
    i = np.flatnonzero(n_in == 1)
    a, b, c, d = s[i].T
    out[i] = a**3 / ((a - b) * (a - c) * (a - d))
    i = np.flatnonzero(n_in == 2)
    a, b, c, d = s[i].T
    out[i] = (
        a * a / ((a - c) * (a - d))
        - a * b * c / ((a - c) * (a - d) * (b - c))
        - b * b * d / ((a - d) * (b - c) * (b - d))
    )
    i = np.flatnonzero(n_in == 3)
    a, b, c, d = s[i].T
    out[i] = 1.0 - (-d) ** 3 / ((a - d) * (b - d) * (c - d))
    return out


def _sorted_desc(f: np.ndarray) -> tuple[np.ndarray, ...]:
    """The four rows of ``f`` (4, n) sorted descending per column, by a sorting network.

    Five compare-exchanges of contiguous rows: the same values as ``np.sort`` along the
    short axis (a sort only moves values), several times faster than its per-column calls.
    """
    a, b = np.maximum(f[0], f[1]), np.minimum(f[0], f[1])
    c, d = np.maximum(f[2], f[3]), np.minimum(f[2], f[3])
    a, c = np.maximum(a, c), np.minimum(a, c)
    b, d = np.maximum(b, d), np.minimum(b, d)
    b, c = np.maximum(b, c), np.minimum(b, c)
    return a, b, c, d


def _positive_fraction_rows(f: np.ndarray) -> np.ndarray:
    """:func:`positive_fraction` of the vertex values ``f`` given as rows, shape (4, n)."""
    s = _sorted_desc(f)
    n_in = (s[0] >= 0).view(np.int8) + (s[1] >= 0) + (s[2] >= 0).view(np.int8)
    n_in += s[3] >= 0
    out = np.where(n_in == 4, 1.0, 0.0)
    i = np.flatnonzero(n_in == 1)
    a, b, c, d = (x[i] for x in s)
    out[i] = a**3 / ((a - b) * (a - c) * (a - d))
    i = np.flatnonzero(n_in == 2)
    a, b, c, d = (x[i] for x in s)
    out[i] = (
        a * a / ((a - c) * (a - d))
        - a * b * c / ((a - c) * (a - d) * (b - c))
        - b * b * d / ((a - d) * (b - c) * (b - d))
    )
    i = np.flatnonzero(n_in == 3)
    a, b, c, d = (x[i] for x in s)
    out[i] = 1.0 - (-d) ** 3 / ((a - d) * (b - d) * (c - d))
    return out


def _vertex_orders() -> np.ndarray:
    """Per inside-vertex bit mask, the vertices inside (ascending) then those outside."""
    out = np.zeros((16, 4), dtype=np.int64)
    for mask in range(16):
        out[mask] = [v for v in range(4) if mask >> v & 1] + [
            v for v in range(4) if not mask >> v & 1
        ]
    return out


_ORDERS = _vertex_orders()
_N_IN = np.array([bin(m).count("1") for m in range(16)], dtype=np.int8)


def _plane_orders() -> tuple[np.ndarray, np.ndarray]:
    """Per code ``sum n_i 5**i`` of the planes' inside-vertex counts ``n_i`` (0..4): the
    cutting planes (``n_i < 4``) by increasing count, ties in plane order, then the
    others; and the number of cutting planes."""
    counts = np.stack(np.unravel_index(np.arange(625), (5, 5, 5, 5), order="F"), axis=1)
    key = np.where(counts < 4, counts, 9)
    return np.argsort(key, axis=1, kind="stable"), (counts < 4).sum(axis=1)


_PLANE_ORDERS, _N_CUT = _plane_orders()


def _cut(v: np.ndarray, rel: np.ndarray, owner: np.ndarray):
    """Keep the part of each tetrahedron where its first plane value is ``>= 0``.

    ``v`` (k, 4, n): the values of the ``k`` planes still to clip by at the four vertices
    of ``n`` tetrahedra, plane-major so that every operation runs on contiguous rows. The
    pieces carry only the ``k - 1`` planes left (the plane cut by is done with, the planes
    no vertex violates never matter), each with its volume ``rel`` relative to the
    original tetrahedron ``owner``. A cut leaves one tetrahedron (one vertex inside) or a
    wedge of three (two or three inside); the vertices are relabelled inside-first in
    ascending order, so every case uses fixed vertex indices.
    """
    k, _, n = v.shape
    inside = (v[0] >= 0.0).view(np.int8)
    mask = inside[0] + 2 * inside[1] + 4 * inside[2] + 8 * inside[3]
    n_in = _N_IN[mask]
    flat = v.reshape(-1)
    whole = np.flatnonzero(mask == 15)
    # gathers by flat index (np.take) run several times faster than fancy indexing by
    # several broadcast index arrays
    rows = (np.arange(1, k)[:, None] * 4 + np.arange(4)[None, :])[:, :, None] * n
    pieces_v, pieces_r, pieces_o = [np.take(flat, rows + whole)], [rel[whole]], [owner[whole]]
    base = (np.arange(k) * 4 * n)[:, None, None]
    for count in (1, 2, 3):
        g = np.flatnonzero(n_in == count)
        if g.size == 0:
            continue
        order = _ORDERS[mask[g]].T  # (4, ng)
        vg = np.take(flat, base + (order * n + g))  # (k, 4, ng), inside vertices first
        f = vg[0]
        rest = vg[1:]
        r, o = rel[g], owner[g]

        def at(a, b, f=f, rest=rest):
            w = f[a] / (f[a] - f[b])
            return rest[:, a] + w * (rest[:, b] - rest[:, a])

        fa, fb, fc, fe = f
        if count == 1:
            pieces_v.append(np.stack([rest[:, 0], at(0, 1), at(0, 2), at(0, 3)], axis=1))
            pieces_r.append(r * (fa**3 / ((fa - fb) * (fa - fc) * (fa - fe))))
            pieces_o.append(o)
            continue
        if count == 2:  # wedge (a, p_ac, p_ad) - (b, p_bc, p_bd)
            w = (rest[:, 0], at(0, 2), at(0, 3), rest[:, 1], at(1, 2), at(1, 3))
            share = (
                fa * fa / ((fa - fc) * (fa - fe)),
                -fa * fb * fc / ((fa - fc) * (fa - fe) * (fb - fc)),
                -fb * fb * fe / ((fa - fe) * (fb - fc) * (fb - fe)),
            )
        else:  # wedge (a, b, c) - (p_ad, p_bd, p_cd)
            w = (rest[:, 0], rest[:, 1], rest[:, 2], at(0, 3), at(1, 3), at(2, 3))
            share = (
                fa / (fa - fe),
                -fb * fe / ((fa - fe) * (fb - fe)),
                fc * fe * fe / ((fa - fe) * (fb - fe) * (fc - fe)),
            )
        for first, sh in enumerate(share):
            pieces_v.append(np.stack(w[first : first + 4], axis=1))
            pieces_r.append(r * sh)
            pieces_o.append(o)
    return (
        np.concatenate(pieces_v, axis=2),
        np.concatenate(pieces_r),
        np.concatenate(pieces_o),
    )


def clipped_fractions(lam: np.ndarray) -> np.ndarray:
    """Fraction of each tetrahedron (given in barycentric coordinates) inside the simplex.

    Parameters
    ----------
    lam : ndarray of shape (n, 4, 4)
        ``lam[t, v, i]``: coordinate ``i`` of vertex ``v`` of tetrahedron ``t``.

    Returns
    -------
    ndarray of shape (n,)

    Notes
    -----
    Only the planes some vertex violates are clipped by. Planes that cut off a single
    vertex (one piece, and a small one) go first; the plane handled last costs nothing
    (closed form), so it is the one that would split most. Each cut carries only the
    planes still to come, plane-major (:func:`_cut`).

    Examples
    --------
    A tetrahedron shifted by half its size along one axis keeps an eighth inside:

    >>> simplex = np.eye(4)
    >>> half = simplex + np.array([0.5, -0.5, 0.0, 0.0])
    >>> clipped_fractions(half[None]).round(12).tolist()
    [0.125]
    """
    lam = np.ascontiguousarray(lam, dtype=np.float64)
    ok = (lam >= 0.0).view(np.int8)
    n_in = ok[:, 0] + ok[:, 1] + ok[:, 2] + ok[:, 3]  # (n, 4) per plane
    # the stable order of the planes by their count of inside vertices, from a table
    n_in = n_in.astype(np.int16)
    code = n_in[:, 0] + 5 * n_in[:, 1] + 25 * n_in[:, 2] + 125 * n_in[:, 3]
    perm, n_cut = _PLANE_ORDERS[code], _N_CUT[code]
    frac = np.ones(lam.shape[0])
    flat = lam.reshape(-1)
    for k in range(1, 5):
        idx = np.flatnonzero(n_cut == k)
        if idx.size == 0:
            continue
        # (k, 4, n): the k cutting planes in clipping order, plane-major
        planes = perm[idx, :k].T
        v = np.take(flat, (idx * 16)[None, None, :] + np.arange(0, 16, 4)[None, :, None]
                    + planes[:, None, :])  # fmt: skip
        owner, rel = np.arange(idx.size), np.ones(idx.size)
        for _ in range(k - 1):
            v, rel, owner = _cut(v, rel, owner)
        frac[idx] = np.bincount(owner, rel * _positive_fraction_rows(v[0]), minlength=idx.size)
    return frac
