"""EIDORS structs (plain-value form) ↔ thoraxmesh types, dispatched on the ``type`` field.

``fwd_model`` ↔ :class:`~solver.model.ForwardModel` (see :mod:`eidors_bridge.mat.fwd_struct`),
``inv_model`` ↔ :class:`~solver.model.InverseModel`, ``image`` ↔
:class:`~eidors_bridge.types.Image`, ``data`` ↔ :class:`~eidors_bridge.types.Data`.
Anything else stays a plain value (dict, array, ...).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from eidors_bridge.errors import FormatError
from eidors_bridge.mat.fwd_struct import fwd_model_from_struct, fwd_model_to_struct
from eidors_bridge.mat.v7 import plain_value
from eidors_bridge.mat.values import dense_array, mat_string
from eidors_bridge.types import Data, Image, StructArray
from solver.errors import ModelError
from solver.model import ForwardModel, InverseModel

__all__ = ["eidors_type", "from_plain", "to_plain"]

#: EIDORS prior function names ↔ the solver's prior names (older aliases read too).
PRIOR_FUNCTIONS = {"laplace": "prior_laplace", "noser": "prior_noser", "tikhonov": "prior_tikhonov"}
_PRIOR_ALIASES = {
    **{v: k for k, v in PRIOR_FUNCTIONS.items()},
    "laplace_image_prior": "laplace",
    "noser_image_prior": "noser",
    "tikhonov_image_prior": "tikhonov",
}
_INV_KNOWN = {
    "type",
    "name",
    "fwd_model",
    "rec_model",
    "solve",
    "hyperparameter",
    "RtR_prior",
    "jacobian_bkgnd",
    "reconst_type",
}


def eidors_type(value: Any) -> str | None:
    """The EIDORS ``type`` of a plain struct (``'fwd_model'``, ...), else ``None``."""
    if isinstance(value, dict) and isinstance(value.get("type"), str):
        return value["type"]
    return None


def _value_of(s: dict, key: str, where: str) -> tuple[Any, dict]:
    """``s[key].value`` and the other sub-fields of ``s[key]``."""
    sub = s.get(key)
    if not isinstance(sub, dict) or "value" not in sub:
        raise FormatError(f"{where} is missing required field {key}.value")
    rest = {k: v for k, v in sub.items() if k != "value"}
    return sub["value"], rest


def inv_model_from_struct(s: dict, where: str = "inv_model") -> InverseModel:
    """An EIDORS ``inv_model`` struct as an :class:`InverseModel`.

    Raises
    ------
    FormatError
        Missing ``fwd_model``, ``hyperparameter.value``, ``jacobian_bkgnd.value`` or
        ``RtR_prior``, or a prior the solver does not implement.
    """
    missing = [f for f in ("fwd_model", "reconst_type") if f not in s]
    if missing:
        raise FormatError(f"{where} is missing required field(s) {', '.join(missing)}")
    if not isinstance(s["fwd_model"], dict):
        raise FormatError(f"{where}.fwd_model must be a struct")
    fwd = fwd_model_from_struct(s["fwd_model"], f"{where}.fwd_model")
    rec = None
    if "rec_model" in s:
        if not isinstance(s["rec_model"], dict):
            raise FormatError(f"{where}.rec_model must be a struct")
        rec = fwd_model_from_struct(s["rec_model"], f"{where}.rec_model")
    extra: dict[str, Any] = {k: v for k, v in s.items() if k not in _INV_KNOWN}
    hp, hp_rest = _value_of(s, "hyperparameter", where)
    bkgnd, bk_rest = _value_of(s, "jacobian_bkgnd", where)
    for key, rest in (("hyperparameter", hp_rest), ("jacobian_bkgnd", bk_rest)):
        if rest:
            extra[key] = rest
    if "RtR_prior" not in s:
        raise FormatError(
            f"{where} has no RtR_prior; thoraxmesh needs 'prior_laplace', 'prior_noser', "
            "'prior_tikhonov' or an RtR matrix"
        )
    prior_raw = s["RtR_prior"]
    if isinstance(prior_raw, str):
        if prior_raw not in _PRIOR_ALIASES:
            raise FormatError(
                f"{where}.RtR_prior {prior_raw!r} is not implemented by the thoraxmesh solver; "
                f"use one of {', '.join(PRIOR_FUNCTIONS.values())} or an RtR matrix"
            )
        prior: Any = _PRIOR_ALIASES[prior_raw]
    else:
        prior = sp.csr_matrix(prior_raw)
    bk = np.asarray(dense_array(bkgnd), dtype=float)
    try:
        return InverseModel(
            fwd_model=fwd,
            rec_model=rec,
            hyperparameter=float(np.ravel(dense_array(hp))[0]),
            prior=prior,
            jacobian_bkgnd=float(bk.ravel()[0]) if bk.size == 1 else bk.ravel(),
            reconst_type=mat_string(s["reconst_type"], f"{where}.reconst_type"),
            solve=mat_string(s.get("solve", "inv_solve_diff_GN_one_step"), f"{where}.solve"),
            name=mat_string(s.get("name", ""), f"{where}.name"),
            extra=extra,
        )
    except ModelError as exc:
        raise FormatError(f"{where}: {exc}") from None


def inv_model_to_struct(imdl: InverseModel, where: str = "inv_model") -> dict[str, Any]:
    """An :class:`InverseModel` as an EIDORS ``inv_model`` struct (dual or single mesh).

    Raises
    ------
    FormatError
        A dual model whose ``coarse2fine`` does not match the reconstruction mesh, or bad
        electrodes.
    """
    fwd = imdl.fwd_model
    rec = imdl.rec_model
    if rec is not None:
        c2f = fwd.coarse2fine
        if c2f is None:
            raise FormatError(
                f"{where}: a dual model (rec_model given) needs fwd_model.coarse2fine "
                "(n_fine_elems x n_coarse_elems)"
            )
        if c2f.shape[1] != rec.n_elems:
            raise FormatError(
                f"{where}: fwd_model.coarse2fine has {c2f.shape[1]} columns but rec_model "
                f"has {rec.n_elems} elements"
            )
    s: dict[str, Any] = {
        "type": "inv_model",
        "name": imdl.name,
        "fwd_model": fwd_model_to_struct(fwd, f"{where}.fwd_model"),
    }
    if rec is not None:
        s["rec_model"] = fwd_model_to_struct(rec, f"{where}.rec_model")
    s["solve"] = imdl.solve
    s["hyperparameter"] = {
        "value": np.float64(imdl.hyperparameter),
        **imdl.extra.get("hyperparameter", {}),
    }
    prior = imdl.prior
    s["RtR_prior"] = (
        PRIOR_FUNCTIONS[prior.lower()] if isinstance(prior, str) else sp.csc_matrix(prior)
    )
    bk = np.asarray(imdl.jacobian_bkgnd, dtype=float)
    s["jacobian_bkgnd"] = {
        "value": np.float64(bk) if bk.size == 1 else bk.ravel(),
        **imdl.extra.get("jacobian_bkgnd", {}),
    }
    s["reconst_type"] = imdl.reconst_type
    for key, value in imdl.extra.items():
        if key not in s and not key.startswith("_"):
            s[key] = value
    return s


def image_from_struct(s: dict, where: str = "image") -> Image:
    """An EIDORS ``image`` struct as an :class:`Image`."""
    if "elem_data" not in s and "node_data" not in s:
        raise FormatError(f"{where} (type 'image') has neither elem_data nor node_data")
    fmdl = s.get("fwd_model")
    model = fwd_model_from_struct(fmdl, f"{where}.fwd_model") if isinstance(fmdl, dict) else None
    extra = {
        k: v
        for k, v in s.items()
        if k not in ("type", "name", "elem_data", "node_data", "fwd_model")
    }
    if fmdl is not None and model is None:
        extra["fwd_model"] = fmdl
    return Image(
        elem_data=None if "elem_data" not in s else np.asarray(dense_array(s["elem_data"])),
        node_data=None if "node_data" not in s else np.asarray(dense_array(s["node_data"])),
        fwd_model=model,
        name=mat_string(s.get("name", ""), f"{where}.name"),
        extra=extra,
    )


def image_to_struct(img: Image, where: str = "image") -> dict[str, Any]:
    """An :class:`Image` as an EIDORS ``image`` struct (``mk_image`` layout)."""
    s: dict[str, Any] = {"type": "image", "name": img.name}
    if img.fwd_model is not None:
        s["fwd_model"] = fwd_model_to_struct(img.fwd_model, f"{where}.fwd_model")
    for key in ("elem_data", "node_data"):
        value = getattr(img, key)
        if value is not None:
            s[key] = np.asarray(value)
    for key, value in img.extra.items():
        if key not in s:
            s[key] = to_plain(value, f"{where}.{key}")
    return s


def data_from_struct(s: dict, where: str = "data") -> Data:
    """An EIDORS ``data`` struct as a :class:`Data`."""
    if "meas" not in s:
        raise FormatError(f"{where} (type 'data') has no meas field")
    extra = {k: v for k, v in s.items() if k not in ("type", "name", "meas")}
    return Data(
        np.asarray(dense_array(s["meas"])), mat_string(s.get("name", ""), f"{where}.name"), extra
    )


def data_to_struct(data: Data, where: str = "data") -> dict[str, Any]:
    """A :class:`Data` as an EIDORS ``data`` struct (``fwd_solve`` layout)."""
    s: dict[str, Any] = {"type": "data", "name": data.name, "meas": np.asarray(data.meas)}
    for key, value in data.extra.items():
        if key not in s:
            s[key] = to_plain(value, f"{where}.{key}")
    return s


_READERS = {
    "fwd_model": fwd_model_from_struct,
    "inv_model": inv_model_from_struct,
    "image": image_from_struct,
    "data": data_from_struct,
}


def from_plain(value: Any, where: str) -> Any:
    """Turn an EIDORS struct into its thoraxmesh type; other values pass unchanged."""
    reader = _READERS.get(eidors_type(value) or "")
    return value if reader is None else reader(value, where)


def to_plain(value: Any, where: str) -> Any:
    """The plain-value form of a thoraxmesh object or of a (nested) plain value."""
    if isinstance(value, ForwardModel):
        return fwd_model_to_struct(value, where)
    if isinstance(value, InverseModel):
        return inv_model_to_struct(value, where)
    if isinstance(value, Image):
        return image_to_struct(value, where)
    if isinstance(value, Data):
        return data_to_struct(value, where)
    value = plain_value(value, where)
    if isinstance(value, dict):
        return {k: to_plain(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, StructArray):
        recs = [
            {k: to_plain(v, f"{where}({i + 1}).{k}") for k, v in r.items()}
            for i, r in enumerate(value.records)
        ]
        return StructArray(value.fields, recs, value.shape)
    if isinstance(value, np.ndarray) and value.dtype == object:
        out = np.empty(value.shape, dtype=object)
        for idx in np.ndindex(value.shape):
            out[idx] = to_plain(value[idx], f"{where}{{{idx}}}")
        return out
    return value
