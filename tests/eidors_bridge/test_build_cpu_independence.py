"""A build's meshes do not depend on the CPU's BLAS kernels (no BLAS product decides where
a mesh vertex goes: :func:`meshgen.types.affine_rows`)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from meshgen.types import affine_rows, transform_points

_BUILD = """
import hashlib, sys
from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.pipeline.build import build_models
args = build_parser().parse_args(["build", "--phantom", "--out", "unused", "--preset", "coarse",
                                  "--hyperparameter", "0.03"])
meshes = build_models(None, options_from_args(args)).meshed.meshes
h = hashlib.sha256()
for m in (meshes.forward, meshes.inverse):
    h.update(m.nodes.tobytes())
    h.update(m.elems.tobytes())
print(meshes.forward.elems.shape[0], h.hexdigest())
"""


def _numpy_blas() -> str:
    """The BLAS numpy was built with (not the first BLAS loaded: MKL may be, for PARDISO)."""
    try:
        return str(np.__config__.CONFIG["Build Dependencies"]["blas"]["name"])
    except (AttributeError, KeyError, TypeError):
        return ""


def test_transform_points_is_the_matrix_product():
    rng = np.random.default_rng(3)
    p = rng.normal(scale=0.2, size=(4000, 3))
    m = rng.normal(size=(2, 3))
    got = transform_points(p, m, np.array([0.5, -1.0]))
    assert got.shape == (4000, 2)
    np.testing.assert_allclose(got, p @ m.T + [0.5, -1.0], rtol=1e-14, atol=1e-15)
    v = m[0]
    np.testing.assert_allclose(transform_points(p, v[None])[:, 0], p @ v, rtol=1e-14, atol=1e-15)
    # 2D points against several normals (the electrode overlap test)
    q = rng.normal(size=(50, 2))
    nrm = rng.normal(size=(7, 2))
    np.testing.assert_allclose(transform_points(q, nrm), q @ nrm.T, rtol=1e-14, atol=1e-15)
    # the same rounding as one multiply and add at a time, whatever the CPU
    want = (p[:, 0] * m[1, 0] + p[:, 1] * m[1, 1]) + p[:, 2] * m[1, 2]
    assert np.array_equal(affine_rows(p, m)[1], want)


@pytest.mark.slow
def test_phantom_meshes_are_the_same_with_other_blas_kernels():
    # OpenBLAS picks its kernels by CPU (FMA or not); OPENBLAS_CORETYPE forces others.
    # Before the point maps were BLAS-free the phantom's forward mesh had 40,185 tets on an
    # AMD EPYC with its own kernels and 39,695 with the Nehalem ones.
    if "openblas" not in _numpy_blas():
        pytest.skip("numpy is not linked to OpenBLAS: OPENBLAS_CORETYPE has no effect")
    out = []
    for core in (None, "Nehalem", "Sandybridge"):
        env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
        if core:
            env["OPENBLAS_CORETYPE"] = core
        run = subprocess.run(
            [sys.executable, "-c", _BUILD], env=env, capture_output=True, text=True, timeout=600
        )
        assert run.returncode == 0, run.stderr[-2000:]
        out.append(run.stdout.split()[-2:])
    assert out[0] == out[1] == out[2], out
