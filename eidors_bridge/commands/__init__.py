"""Sub-commands of the ``thoraxmesh`` CLI, one module each.

Found automatically by :mod:`eidors_bridge.cli`.
"""
