"""thoraxmesh.eidors_bridge: EIDORS .mat structs both ways, GNU Octave + EIDORS cross-checks,
and the ``thoraxmesh`` command line."""

from eidors_bridge.errors import BridgeError, FormatError, OctaveError

__all__ = ["BridgeError", "FormatError", "OctaveError"]
