"""The :class:`EITRecording` that every device reader returns."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from eidors_bridge.devices._frames import frame_indices
from eidors_bridge.errors import FormatError

__all__ = ["EITRecording"]


@dataclass(frozen=True, eq=False, repr=False)
class EITRecording:
    """Measured EIT frames of one file, laid out as EIDORS' ``eidors_readdata`` returns them.

    Parameters
    ----------
    frames : ndarray of shape (n_meas, n_frames)
        One column per frame, float64 (complex128 for devices that give phase). Units are
        the device's own (see ``notes``); only ratios and differences are meaningful.
    meas_select : ndarray of shape (n_meas,), bool, or None
        For frames in the full ``n_elec**2`` layout, True on the measurements taken on
        non-driven electrodes (208 of 256 for 16 electrodes), the EIDORS
        ``fwd_model.meas_select``. None when every row is already a non-driven measurement.
    n_elec : int or None
        Electrodes on the ring; None when the file does not say (EIDORS data structs).
    frame_rate : float or None
        Frames per second, when the file or its documentation gives it.
    device : str
        The instrument, e.g. ``'Viasys/Goettingen GoeMF II'``.
    format : str
        Registry name of the reader that produced this, e.g. ``'get'``.
    source : str
        The file read (and the variable, for .mat files).
    frame_index : ndarray of shape (n_frames,), int64, optional
        0-based number of each column's frame in the file; ``arange(n_frames)`` by default.
    rotate_meas : bool
        True when the measurement order restarts after the drive pair for every
        stimulation (EIDORS ``'rotate_meas'``); False for the fixed order.
    inj : tuple of int
        EIDORS ``mk_stim_patterns`` injection offsets: ``(0, 1)`` drives current out of
        electrode ``s`` and into ``s + 1`` (EIDORS ``'{ad}'``); ``(1, 0)`` is the reverse.
    meas_current : bool
        True when the rows touching driven electrodes hold real readings (the device also
        measures there); False when they are padding.
    amplitude : float or None
        Injected current in ampere when known.
    electrode_order : str
        What the format or its documentation says about where electrode 1 is and which way
        the numbering runs.
    notes : str
        Units, sign and anything else a reconstruction needs.
    meta : dict
        Extra per-file arrays and header fields (e.g. injected currents, aux channels).
    """

    frames: np.ndarray
    meas_select: np.ndarray | None
    n_elec: int | None
    frame_rate: float | None
    device: str
    format: str
    source: str = ""
    frame_index: np.ndarray | None = None
    rotate_meas: bool = False
    inj: tuple[int, int] = (0, 1)
    meas_current: bool = False
    amplitude: float | None = None
    electrode_order: str = ""
    notes: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        frames = np.asarray(self.frames)
        if frames.ndim == 1:
            frames = frames[:, None]
        if frames.ndim != 2:
            raise FormatError(f"frames must be (n_meas, n_frames), got shape {frames.shape}")
        frames = frames.astype(np.complex128 if np.iscomplexobj(frames) else np.float64)
        object.__setattr__(self, "frames", frames)
        if self.meas_select is not None:
            sel = np.asarray(self.meas_select).ravel()
            if sel.shape != (frames.shape[0],):
                raise FormatError(
                    f"meas_select has {sel.size} entries but frames have {frames.shape[0]} rows"
                )
            object.__setattr__(self, "meas_select", sel.astype(bool))
        if self.frame_index is None:
            idx = np.arange(frames.shape[1], dtype=np.int64)
        else:
            idx = np.asarray(self.frame_index, dtype=np.int64).ravel()
            if idx.shape != (frames.shape[1],):
                raise FormatError(
                    f"frame_index has {idx.size} entries but there are {frames.shape[1]} frames"
                )
        object.__setattr__(self, "frame_index", idx)
        object.__setattr__(self, "inj", tuple(int(i) for i in self.inj))

    @property
    def n_meas(self) -> int:
        """Rows of :attr:`frames`."""
        return int(self.frames.shape[0])

    @property
    def n_frames(self) -> int:
        """Columns of :attr:`frames`."""
        return int(self.frames.shape[1])

    @property
    def selected(self) -> np.ndarray:
        """The non-driven measurements only, shape ``(n_selected, n_frames)``.

        ``frames[meas_select]`` when there is a selection, otherwise :attr:`frames`.
        """
        if self.meas_select is None:
            return self.frames
        return self.frames[self.meas_select]

    @property
    def times(self) -> np.ndarray | None:
        """Time of each frame in seconds from the file's first frame, or None."""
        if not self.frame_rate:
            return None
        return self.frame_index / float(self.frame_rate)

    def stim_patterns_call(self) -> str:
        """The EIDORS ``mk_stim_patterns`` call whose ``stimulation`` and ``meas_select``
        match this layout (amplitude 1 A when the file gives none), for ``n_elec`` known.

        Examples
        --------
        >>> import numpy as np
        >>> r = EITRecording(np.zeros((256, 1)), None, 16, None, 'demo', 'demo')
        >>> r.stim_patterns_call()
        "mk_stim_patterns(16,1,[0,1],[0,1],{'no_meas_current','no_rotate_meas'},1)"
        """
        if self.n_elec is None:
            raise FormatError(
                f"{self.source or 'this recording'}: the number of electrodes is unknown, "
                "so no stimulation pattern can be named; take it from the model"
            )
        cur = (
            "meas_current"
            if self.meas_current and self.meas_select is None
            else ("no_meas_current")
        )
        rot = "rotate_meas" if self.rotate_meas else "no_rotate_meas"
        amp = 1 if self.amplitude is None else f"{self.amplitude:g}"
        return (
            f"mk_stim_patterns({self.n_elec},1,[{self.inj[0]},{self.inj[1]}],[0,1],"
            f"{{'{cur}','{rot}'}},{amp})"
        )

    def select(self, frames: Any) -> EITRecording:
        """A copy holding only some of these frames.

        Parameters
        ----------
        frames : str, int, slice, sequence of int or None
            Positions among this recording's columns, in the syntax of
            :func:`eidors_bridge.devices.frame_indices` (``'10-20'``, ``'0,5,9'``, ...).

        Returns
        -------
        EITRecording
        """

        idx = frame_indices(frames, self.n_frames, what=self.source or "recording")
        return replace(self, frames=self.frames[:, idx], frame_index=self.frame_index[idx])

    def __repr__(self) -> str:
        sel = "" if self.meas_select is None else f", {int(self.meas_select.sum())} selected"
        rate = "" if self.frame_rate is None else f", {self.frame_rate:g} frames/s"
        return (
            f"EITRecording({self.format!r}, {self.n_meas} meas x {self.n_frames} frames{sel}"
            f"{rate}, n_elec={self.n_elec}, source={self.source!r})"
        )
