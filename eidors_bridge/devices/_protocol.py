"""Index maps of the adjacent-drive, adjacent-measure protocol that every reader shares.

Vocabulary (0-based, ``n`` electrodes on one ring):

* stimulation ``s`` drives current between electrodes ``s`` and ``s + 1`` (mod ``n``);
* measurement pair ``m`` is the difference between electrodes ``m`` and ``m + 1`` (mod ``n``);
* the *full* layout holds ``n * n`` numbers, the one of stimulation ``s`` and pair ``m`` at
  position ``n * s + m`` (EIDORS' 256-number frame for 16 electrodes, ``'no_rotate_meas'``);
* a pair touches the drive when ``(m - s) mod n`` is ``n - 1``, ``0`` or ``1``; the other
  ``n * (n - 3)`` pairs (208 of 256) are the non-driven measurements;
* the *rotated* layout lists, per stimulation, only the non-driven pairs starting from the
  one just past the drive: ``m = s + 2, s + 3, ..., s + n - 2`` (EIDORS ``'rotate_meas'``).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "adjacent_meas_select",
    "reciprocal_rotated",
    "rotated_positions",
    "stim_meas_of_full",
]


def stim_meas_of_full(n_elec: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Stimulation and measurement-pair number of each position of the full layout.

    Parameters
    ----------
    n_elec : int
        Electrodes on the ring.

    Returns
    -------
    stim, meas : ndarray of shape (n_elec**2,)
        ``stim[k]``, ``meas[k]`` for position ``k = n_elec * stim + meas``.

    Examples
    --------
    >>> s, m = stim_meas_of_full(4)
    >>> s[5].item(), m[5].item()
    (1, 1)
    """
    k = np.arange(n_elec * n_elec, dtype=np.int64)
    return k // n_elec, k % n_elec


def adjacent_meas_select(n_elec: int = 16) -> np.ndarray:
    """Mask of the full layout keeping the measurements on non-driven electrodes.

    This is the ``meas_select`` of EIDORS'
    ``mk_stim_patterns(n_elec, 1, [0,1], [0,1], {'no_meas_current'}, 1)``.

    Parameters
    ----------
    n_elec : int
        Electrodes on the ring.

    Returns
    -------
    ndarray of shape (n_elec**2,), bool
        ``n_elec * (n_elec - 3)`` entries are True (208 for 16 electrodes).

    Examples
    --------
    >>> int(adjacent_meas_select(16).sum())
    208
    """
    s, m = stim_meas_of_full(n_elec)
    d = (m - s) % n_elec
    return (d >= 2) & (d <= n_elec - 2)


def rotated_positions(n_elec: int = 16) -> np.ndarray:
    """Full-layout position of each entry of the rotated (``'rotate_meas'``) layout.

    Parameters
    ----------
    n_elec : int
        Electrodes on the ring.

    Returns
    -------
    ndarray of shape (n_elec * (n_elec - 3),), int64
        ``full[rotated_positions(n)] = rotated`` turns a rotated frame into a full one and
        ``rotated = full[rotated_positions(n)]`` goes back.

    Examples
    --------
    >>> rotated_positions(16)[:3].tolist(), rotated_positions(16)[26:28].tolist()
    ([2, 3, 4], [36, 37])
    """
    per = n_elec - 3
    s = np.repeat(np.arange(n_elec, dtype=np.int64), per)
    j = np.tile(np.arange(per, dtype=np.int64), n_elec)
    return n_elec * s + (s + 2 + j) % n_elec


def reciprocal_rotated(n_elec: int = 16) -> np.ndarray:
    """For each rotated-layout entry, the index of its reciprocal entry.

    Reciprocity swaps drive and measurement: stimulation ``s`` read on pair ``m`` equals
    stimulation ``m`` read on pair ``s`` in a linear, passive body.

    Parameters
    ----------
    n_elec : int
        Electrodes on the ring.

    Returns
    -------
    ndarray of shape (n_elec * (n_elec - 3),), int64
        An involution: ``r[r] == arange(len(r))``.

    Examples
    --------
    >>> r = reciprocal_rotated(16)
    >>> r[0].item(), bool((r[r] == range(208)).all())
    (38, True)
    """
    per = n_elec - 3
    s = np.repeat(np.arange(n_elec, dtype=np.int64), per)
    m = (s + 2 + np.tile(np.arange(per, dtype=np.int64), n_elec)) % n_elec
    # The reciprocal is stimulation m, pair s: its slot in block m is (s - m - 2) mod n.
    return per * m + (s - m - 2) % n_elec
