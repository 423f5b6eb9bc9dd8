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


def _patterns():
    """Per inside-vertex bit mask: (inside vertices, outside vertices)."""
    out = {}
    for mask in range(1, 15):
        ins = [v for v in range(4) if mask >> v & 1]
        outs = [v for v in range(4) if not mask >> v & 1]
        out[mask] = (ins, outs)
    return out


_PATTERNS = _patterns()


def _split(tets, owner, rel, i):
    """Keep the part of each tetrahedron with coordinate ``i >= 0``, as tetrahedra.

    A cut leaves one tetrahedron (one vertex inside) or a wedge of three (two or three
    inside).  ``rel`` is each piece's volume relative to its original tetrahedron;
    children get their parent's ``rel`` times the closed-form share of their
    sub-tetrahedron, so no determinants are needed.  Pieces are grouped by which vertices
    are inside so that every group uses fixed vertex indices.
    """
    d = tets[:, :, i]
    mask = (d >= 0.0) @ np.array([1, 2, 4, 8])
    whole = mask == 15
    cut = np.flatnonzero((mask > 0) & ~whole)
    order = cut[np.argsort(mask[cut], kind="stable")]
    ms = mask[order]
    bounds = np.searchsorted(ms, np.arange(1, 16))
    n_child = {1: 1, 2: 3, 3: 3}
    sizes = {p: bounds[p] - bounds[p - 1] for p in range(1, 15)}
    total = int(whole.sum()) + sum(n_child[len(_PATTERNS[p][0])] * sizes[p] for p in sizes)
    out_t = np.empty((total, 4, 4))
    out_o = np.empty(total, dtype=np.int64)
    out_r = np.empty(total)
    n0 = int(whole.sum())
    out_t[:n0], out_o[:n0], out_r[:n0] = tets[whole], owner[whole], rel[whole]
    pos = n0
    src_t, src_o, src_r, src_d = tets[order], owner[order], rel[order], d[order]
    for p in range(1, 15):
        lo, hi = bounds[p - 1], bounds[p]
        if hi == lo:
            continue
        ts, ds, o, r = src_t[lo:hi], src_d[lo:hi], src_o[lo:hi], src_r[lo:hi]
        ins, outs = _PATTERNS[p]
        n = hi - lo

        def at(a, b, ts=ts, ds=ds):
            w = ds[:, a] / (ds[:, a] - ds[:, b])
            return ts[:, a] + w[:, None] * (ts[:, b] - ts[:, a])

        if len(ins) == 1:
            a, (b, c, e) = ins[0], outs
            fa, fb, fc, fe = ds[:, a], ds[:, b], ds[:, c], ds[:, e]
            blk = out_t[pos : pos + n]
            blk[:, 0], blk[:, 1], blk[:, 2], blk[:, 3] = ts[:, a], at(a, b), at(a, c), at(a, e)
            out_o[pos : pos + n] = o
            out_r[pos : pos + n] = r * (fa**3 / ((fa - fb) * (fa - fc) * (fa - fe)))
            pos += n
            continue
        if len(ins) == 2:  # wedge (a, p_ac, p_ad) - (b, p_bc, p_bd)
            (a, b), (c, e) = ins, outs
            fa, fb, fc, fe = ds[:, a], ds[:, b], ds[:, c], ds[:, e]
            w = (ts[:, a], at(a, c), at(a, e), ts[:, b], at(b, c), at(b, e))
            share = (
                fa * fa / ((fa - fc) * (fa - fe)),
                -fa * fb * fc / ((fa - fc) * (fa - fe) * (fb - fc)),
                -fb * fb * fe / ((fa - fe) * (fb - fc) * (fb - fe)),
            )
        else:  # wedge (a, b, c) - (p_ad, p_bd, p_cd)
            (a, b, c), (e,) = ins, outs
            fa, fb, fc, fe = ds[:, a], ds[:, b], ds[:, c], ds[:, e]
            w = (ts[:, a], ts[:, b], ts[:, c], at(a, e), at(b, e), at(c, e))
            share = (
                fa / (fa - fe),
                -fb * fe / ((fa - fe) * (fb - fe)),
                fc * fe * fe / ((fa - fe) * (fb - fe) * (fc - fe)),
            )
        for verts, sh in zip(((0, 1, 2, 3), (1, 2, 3, 4), (2, 3, 4, 5)), share, strict=True):
            blk = out_t[pos : pos + n]
            for slot, v in enumerate(verts):
                blk[:, slot] = w[v]
            out_o[pos : pos + n] = o
            out_r[pos : pos + n] = r * sh
            pos += n
    return out_t, out_o, out_r


def clipped_fractions(lam: np.ndarray) -> np.ndarray:
    """Fraction of each tetrahedron (given in barycentric coordinates) inside the simplex.

    Planes that cut off a single vertex (one piece, and a small one) go first; the plane
    handled last costs nothing (closed form), so it is the one that would split most.
    """
    n_in = (lam >= 0.0).sum(axis=1)  # (n, 4) per plane
    cutting = n_in < 4
    perm = np.argsort(np.where(cutting, n_in, 9), axis=1, kind="stable")
    lam = np.take_along_axis(lam, perm[:, None, :], axis=2)
    n_cut = cutting.sum(axis=1)
    frac = np.ones(lam.shape[0])
    for k in range(1, 5):
        idx = np.flatnonzero(n_cut == k)
        if idx.size == 0:
            continue
        tets, owner, rel = lam[idx], np.arange(idx.size), np.ones(idx.size)
        for i in range(k - 1):
            tets, owner, rel = _split(tets, owner, rel, i)
        v = rel * positive_fraction(tets[:, :, k - 1])
        frac[idx] = np.bincount(owner, v, minlength=idx.size)
    return frac
