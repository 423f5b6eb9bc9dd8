"""CLI start-up: ``thoraxmesh --help`` imports no command module and no numerics; a
command imports only its own module; lazy package attributes behave like eager ones."""

from __future__ import annotations

import importlib
import json
import pkgutil
import subprocess
import sys

import pytest

import eidors_bridge
import meshgen
from eidors_bridge import commands
from eidors_bridge.cli import COMMANDS, build_parser, command_module, main
from meshgen.lazy import lazy_attributes

#: Modules that ``thoraxmesh --help`` must not import (each costs from 0.1 to 2 s).
_HEAVY = ("numpy", "scipy", "solver", "pyvista", "distributed", "zarr", "h5py", "pyeit")


def _last_line(code: str) -> str:
    """The last line a fresh interpreter prints after running ``code``."""
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    return done.stdout.splitlines()[-1]


def _imported_after(code: str) -> dict[str, bool]:
    """Which of :data:`_HEAVY` (and command modules) a fresh interpreter imported."""
    probe = (
        "import sys, json\n"
        f"{code}\n"
        "mods = set(sys.modules)\n"
        f"out = {{m: any(k == m or k.startswith(m + '.') for k in mods) for m in {_HEAVY!r}}}\n"
        "out['commands'] = sorted(\n"
        "    k for k in mods if k.startswith('eidors_bridge.commands.') and '._' not in k\n"
        ")\n"
        "print(json.dumps(out))\n"
    )
    return json.loads(_last_line(probe))


def test_table_matches_the_command_modules():
    """Every command module is in the table, with its own NAME and HELP (no drift)."""
    found = {}
    for info in pkgutil.iter_modules(commands.__path__):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{commands.__name__}.{info.name}")
        found[mod.NAME] = mod.HELP
        assert command_module(mod.NAME) is mod
    assert found == COMMANDS
    with pytest.raises(KeyError, match="no thoraxmesh command 'yawn'"):
        command_module("yawn")


def test_help_imports_no_command_and_no_numerics():
    out = _imported_after(
        "from eidors_bridge.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass"
    )
    assert out.pop("commands") == []
    assert not any(out.values()), out


def test_a_command_imports_only_its_module_and_lists_all_its_options(capsys):
    out = _imported_after(
        "from eidors_bridge.cli import main\n"
        "try:\n    main(['export', '--help'])\nexcept SystemExit:\n    pass"
    )
    assert out["commands"] == ["eidors_bridge.commands.export"]
    assert not out["distributed"]  # dataset's Dask stays out of export
    assert not out["pyeit"]  # only the pyEIT loader needs pyEIT
    # CMD --help lists every option the full parser has for CMD
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    for name in ("dataset", "export"):
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0
        text = capsys.readouterr().out
        options = [s for a in sub.choices[name]._actions for s in a.option_strings]
        assert options and all(s in text for s in options), name


def test_unknown_command_and_no_command():
    with pytest.raises(SystemExit) as exc:
        main(["yawn"])
    assert exc.value.code == 2
    assert main([]) == 2


def test_lazy_package_attributes_are_the_defining_modules_objects():
    # the test process may have imported them already: compare with the defining module
    from meshgen.thorax import mesh_thorax

    assert meshgen.mesh_thorax is mesh_thorax
    assert eidors_bridge.read_mat is importlib.import_module("eidors_bridge.mat.matfile").read_mat
    assert set(meshgen.__all__) <= set(dir(meshgen))
    assert set(eidors_bridge.__all__) <= set(dir(eidors_bridge))
    assert meshgen.io.__name__ == "meshgen.io"  # a submodule by attribute, as before
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        _ = meshgen.nothing_here
    with pytest.raises(ValueError, match="equal to their module"):
        lazy_attributes("meshgen", {"thorax": "meshgen.thorax"})


def test_build_command_module_leaves_the_pipeline_stages_unimported():
    """``thoraxmesh build --help`` imports the build command, not the build itself."""
    probe = (
        "import sys, eidors_bridge.commands.build\n"
        "print(sorted(m for m in ('eidors_bridge.pipeline.build', 'eidors_bridge.figures',\n"
        "    'eidors_bridge.pipeline.reconstruct', 'eidors_bridge.pipeline.simulate')\n"
        "    if m in sys.modules))\n"
    )
    assert _last_line(probe) == "[]"


def test_pipeline_build_is_the_function_whatever_was_imported_first():
    # a fresh interpreter each: the submodule first, or the package name first
    for first in ("import eidors_bridge.pipeline.build", "import eidors_bridge.pipeline"):
        probe = (
            f"{first}\n"
            "import sys\n"
            "from eidors_bridge.pipeline import build, build_models\n"
            "import eidors_bridge.pipeline.build_many\n"
            "from eidors_bridge import pipeline\n"
            "mod = sys.modules['eidors_bridge.pipeline.build']\n"
            "print(callable(build) and build is mod.build is pipeline.build and\n"
            "      build_models is mod.build_models and 'build' in dir(pipeline))\n"
        )
        assert _last_line(probe) == "True", first
