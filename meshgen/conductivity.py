"""Tissue conductivities per forward-mesh region, and the ``--conductivities FILE.json`` reader.

Defaults are rounded values of the parametric (4-Cole-Cole) tissue models of Gabriel,
Lau and Gabriel (1996), "The dielectric properties of biological tissues: III. Parametric
models for the dielectric spectrum of tissues", Phys. Med. Biol. 41:2271-2293, read at
100 kHz (EIT devices drive at 50-200 kHz; between 50 and 100 kHz these values change by
less than 10 %, bone and lung least):

==================  =========  =====================================================
name                S/m        tissue of Gabriel et al. (1996) at 100 kHz
==================  =========  =====================================================
``soft_tissue``     0.35       muscle (mean of along and across the fibres)
``right_lung``      0.27       lung, deflated: the reference (expiration) frame
``left_lung``       0.27       lung, deflated
``lung_inflated``   0.11       lung, inflated: the lung frame of ``simulate``
``heart``           0.70       blood (the heart region is mostly its blood-filled chambers)
``great_vessels``   0.70       blood
``bone``            0.02       bone, cortical
==================  =========  =====================================================

A conductivity file is a strict JSON object mapping some of these names to S/m, e.g.
``{"heart": 0.6, "bone": 0.015}``; the others keep their defaults. Values must lie in
:data:`BOUNDS` (non-positive values are refused: the forward problem needs sigma > 0);
unknown names, duplicate names, ``NaN`` and non-numbers are refused with the name given.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from typing import Any

from meshgen.errors import MeshgenError

__all__ = [
    "BOUNDS",
    "GABRIEL_1996",
    "SOURCE",
    "ConductivityError",
    "conductivities",
    "read_conductivities",
]

#: Default conductivities (S/m) per region name, Gabriel et al. (1996) at 100 kHz.
GABRIEL_1996: dict[str, float] = {
    "soft_tissue": 0.35,
    "right_lung": 0.27,
    "left_lung": 0.27,
    "lung_inflated": 0.11,
    "heart": 0.70,
    "great_vessels": 0.70,
    "bone": 0.02,
}

#: Where the defaults come from (recorded next to the values in the outputs).
SOURCE = "Gabriel, Lau & Gabriel 1996, Phys Med Biol 41:2271, at 100 kHz"

#: Accepted range (S/m): from well below fat and cortical bone to above sea water.
BOUNDS = (1e-4, 10.0)


class ConductivityError(MeshgenError):
    """A conductivity file or value that cannot be used."""


def _check(name: str, value: Any, where: str) -> float:
    if name not in GABRIEL_1996:
        raise ConductivityError(
            f"{where}: unknown conductivity name {name!r}; known: {', '.join(GABRIEL_1996)}"
        )
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConductivityError(f"{where}: {name} must be a number in S/m, got {value!r}")
    x = float(value)
    lo, hi = BOUNDS
    if not math.isfinite(x) or x <= 0:
        raise ConductivityError(
            f"{where}: {name} = {value!r} S/m; a conductivity must be a positive number"
        )
    if not lo <= x <= hi:
        raise ConductivityError(
            f"{where}: {name} = {x:g} S/m is outside {lo:g}..{hi:g} S/m (tissues lie within)"
        )
    return x


def conductivities(overrides: Mapping[str, Any] | None = None, where: str = "conductivities"):
    """The defaults with ``overrides`` (name -> S/m) applied, each checked.

    Returns
    -------
    dict of str to float

    Raises
    ------
    ConductivityError
        An unknown name, a non-number, a value outside :data:`BOUNDS` or not positive.

    >>> conductivities({"heart": 0.6})["heart"], conductivities()["bone"]
    (0.6, 0.02)
    """
    out = dict(GABRIEL_1996)
    for name, value in (overrides or {}).items():
        out[name] = _check(str(name), value, where)
    return out


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ConductivityError(f"conductivity {k!r} is given twice")
        out[k] = v
    return out


def _no_constants(text: str) -> float:
    raise ConductivityError(f"{text} is not a conductivity (JSON has no NaN or Infinity)")


def read_conductivities(path: str | os.PathLike) -> dict[str, float]:
    """Read a conductivity file: the defaults with the file's values applied.

    Raises
    ------
    ConductivityError
        Missing or unreadable file, not strict JSON, not an object, duplicate or unknown
        names, values that are not positive numbers within :data:`BOUNDS`; the message
        names the file.
    """
    where = str(path)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except FileNotFoundError:
        raise ConductivityError(f"conductivity file {where} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConductivityError(f"conductivity file {where} cannot be read: {exc}") from None
    try:
        data = json.loads(text, object_pairs_hook=_no_duplicates, parse_constant=_no_constants)
    except ConductivityError as exc:
        raise ConductivityError(f"{where}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ConductivityError(f"conductivity file {where} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ConductivityError(
            f"{where}: a conductivity file is a JSON object of name -> S/m, "
            f'e.g. {{"heart": 0.7}}; got {type(data).__name__}'
        )
    return conductivities(data, where)
