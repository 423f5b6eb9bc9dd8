"""Small types for the EIDORS structs that are not models: images, data, struct arrays.

Forward and inverse models use the solver's own types (:mod:`solver.model`); an EIDORS
``image`` becomes an :class:`Image`, a ``data`` struct a :class:`Data`, and a MATLAB struct
array that is not an EIDORS struct a :class:`StructArray`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from solver.model import ForwardModel

__all__ = ["Data", "Image", "StructArray"]


@dataclass(frozen=True, eq=False)
class Image:
    """An EIDORS ``image``: values on the elements (or nodes) of a model.

    Parameters
    ----------
    elem_data : ndarray of shape (n_elems,) or (n_elems, n_frames), optional
        Conductivity (S/m) or conductivity change per element. With a dual model it may
        have one value per coarse element instead.
    node_data : ndarray of shape (n_nodes,) or (n_nodes, n_frames), optional
        Values per node (EIDORS ``node_data``), e.g. node voltages.
    fwd_model : ForwardModel, optional
        The model the values belong to.
    name : str
        Image name.
    extra : mapping
        Other fields of the struct, kept for round trips.

    Examples
    --------
    >>> Image(elem_data=np.ones(3)).n_values
    3
    """

    elem_data: np.ndarray | None = None
    node_data: np.ndarray | None = None
    fwd_model: ForwardModel | None = None
    name: str = "thoraxmesh image"
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key in ("elem_data", "node_data"):
            value = getattr(self, key)
            if value is not None:
                arr = np.asarray(value)
                if arr.ndim == 2 and arr.shape[1] == 1:
                    arr = arr[:, 0]
                object.__setattr__(self, key, arr)
        object.__setattr__(self, "extra", dict(self.extra))

    @property
    def n_values(self) -> int:
        """Number of rows of ``elem_data`` (or ``node_data`` when there is no elem_data)."""
        data = self.elem_data if self.elem_data is not None else self.node_data
        return 0 if data is None else int(np.shape(data)[0])

    def with_(self, **changes: Any) -> Image:
        """A copy with some fields replaced."""
        return replace(self, **changes)


@dataclass(frozen=True, eq=False)
class Data:
    """An EIDORS ``data`` struct: measured or simulated voltages.

    Parameters
    ----------
    meas : ndarray of shape (n_meas,) or (n_meas, n_frames)
        Measurements in volt, stacked stimulation after stimulation.
    name : str
        Data name.
    extra : mapping
        Other fields (``time``, ``volt``, ...), kept for round trips.

    Examples
    --------
    >>> Data(np.zeros((4, 1))).meas.shape
    (4,)
    """

    meas: np.ndarray
    name: str = "thoraxmesh data"
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        arr = np.asarray(self.meas)
        if arr.ndim == 2 and arr.shape[1] == 1:
            arr = arr[:, 0]
        object.__setattr__(self, "meas", arr)
        object.__setattr__(self, "extra", dict(self.extra))

    def with_(self, **changes: Any) -> Data:
        """A copy with some fields replaced."""
        return replace(self, **changes)


@dataclass(eq=False)
class StructArray:
    """A MATLAB struct array (a scalar struct is a plain ``dict`` instead).

    Parameters
    ----------
    fields : sequence of str
        Field names, in file order; every element has all of them.
    records : sequence of dict
        One dict per element, in MATLAB (column-major) order.
    shape : tuple of int, optional
        MATLAB size; ``(1, len(records))`` when omitted.

    Examples
    --------
    >>> s = StructArray(["a"], [{"a": 1.0}, {"a": 2.0}])
    >>> s.shape, len(s), s[1]["a"]
    ((1, 2), 2, 2.0)
    """

    fields: Sequence[str]
    records: Sequence[dict]
    shape: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        self.fields = tuple(self.fields)
        self.records = [dict(r) for r in self.records]
        if self.shape is None:
            self.shape = (1, len(self.records))
        self.shape = tuple(int(s) for s in self.shape)
        if int(np.prod(self.shape)) != len(self.records):
            raise ValueError(f"struct array shape {self.shape} but {len(self.records)} records")
        for r in self.records:
            missing = [f for f in self.fields if f not in r]
            if missing or len(r) != len(self.fields):
                raise ValueError(
                    f"struct array records must all have the fields {self.fields}, got {tuple(r)}"
                )

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> dict:
        return self.records[i]

    def __iter__(self):
        return iter(self.records)

    def __repr__(self) -> str:
        return f"StructArray(shape={self.shape}, fields={self.fields})"
