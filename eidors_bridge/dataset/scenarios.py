"""Scenarios of ``thoraxmesh dataset``: what changes between the reference and the data frame.

Every sample is a pair of frames on one model: the **reference** (``vh``: every tissue at
its conductivity, from the build's ``conductivities.json`` or else :data:`REFERENCE`; lungs
at end-expiration, nominal contact impedance) and the **data frame** (``vi``), which one
scenario of the table below draws from its parameter ranges. Parameters are drawn uniformly
from the ranges (sides from the choices); all conductivities are in S/m, layers are measured
in *lung depth* ``d`` in [0, 1] along gravity for a supine patient: ``d = 0`` at the most
anterior (non-dependent) lung element, ``d = 1`` at the most posterior (dependent) one
(coordinates are patient RAS, ``+y`` anterior: :mod:`meshgen.types`). Layer edges are soft
(a linear ramp :data:`EDGE` deep).

Scenarios (parameter ranges inclusive; ``side`` one of ``both``, ``right``, ``left``
where listed, else ``right`` / ``left``):

* ``breathing``: lung sigma * (1 - tidal * depth_of_change * w(d)),
  w(d) = (1 + gradient (2d - 1)) * 2 * share of the side (right_share, 1 - right_share);
  tidal [0, 1], depth_of_change [0.15, 0.35], gradient [-0.6, 0.6] (> 0: more change in
  dependent lung, spontaneous breathing; < 0: non-dependent, ventilated), right_share
  [0.4, 0.6].
* ``atelectasis``: dependent layer (d > 1 - thickness) * factor; thickness [0.1, 0.5],
  factor [1.5, 3], side both/right/left.
* ``overdistension``: non-dependent layer (d < thickness) * factor; thickness [0.1, 0.4],
  factor [0.5, 0.8], side both/right/left.
* ``pneumothorax``: non-dependent layer of one lung set to gas (:data:`GAS` S/m);
  thickness [0.05, 0.25], side right/left.
* ``effusion``: dependent layer of one lung set to pleural fluid; thickness [0.05, 0.3],
  fluid [1.2, 1.8] S/m, side right/left.
* ``injury``: one whole lung * factor (oedema); factor [1.3, 2.5], side right/left.
* ``heart``: heart region * (1 + change) (blood volume); change [-0.15, 0.15]; only on
  models with a region named ``heart``.
* ``contact``: z_contact of n_electrodes random electrodes * factor; n_electrodes [1, 4],
  factor [0.5, 5] (conductivity at the reference).
* ``random``: reference * exp(amplitude * f(x)), f a unit-variance Gaussian random field
  (squared-exponential kernel of correlation length, 128 random Fourier features,
  evaluated in float32 since :data:`SCENARIO_VERSION` 2) at the nodes, averaged per
  element; length [0.02, 0.08] m, amplitude [0.05, 0.3].

:data:`SCENARIO_VERSION` numbers the way the table turns a sample's draws into its
frames; a store records it and ``--resume`` refuses a store made with another one (its
samples would not match those the run adds).

Every draw is
made from the sample's own generator (:func:`sample_rng`), so sample ``i`` of seed ``s`` is
the same on any machine and any number of workers.

>>> rng = sample_rng(0, 3)
>>> name = choose_scenario(rng, ("breathing", "random"))
>>> name in ("breathing", "random")
True
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from eidors_bridge.errors import FormatError
from meshgen.conductivity import GABRIEL_1996
from meshgen.conductivity import conductivities as conductivity_table
from solver.model import ForwardModel

__all__ = [
    "EDGE",
    "GAS",
    "REFERENCE",
    "SCENARIOS",
    "SCENARIO_VERSION",
    "Anatomy",
    "Draw",
    "Scenario",
    "choose_scenario",
    "draw",
    "sample_rng",
]

#: Default reference conductivities in S/m: the project's tissue table
#: (:data:`meshgen.conductivity.GABRIEL_1996`, Gabriel et al. 1996 at 100 kHz): soft
#: tissue, deflated (expiration) lung, heart and great-vessel blood, cortical bone. A model
#: built with ``--conductivities`` uses its own table (:attr:`Anatomy.conductivities`).
REFERENCE = {
    "tissue": GABRIEL_1996["soft_tissue"],
    "lung": GABRIEL_1996["right_lung"],
    "heart": GABRIEL_1996["heart"],
    "vessels": GABRIEL_1996["great_vessels"],
    "bone": GABRIEL_1996["bone"],
}
#: Conductivity of the pneumothorax gas layer (S/m): non-conducting, but positive so the
#: system matrix stays positive definite.
GAS = 1e-4
#: Depth of the soft edge of a layer, as a fraction of lung depth.
EDGE = 0.05
#: Random Fourier features of the Gaussian random field.
_FEATURES = 128
#: Version of the scenario table's frames: 1 until session 7 (random field in float64),
#: 2 since (the same draws, the random field's features in float32: its samples differ
#: from version 1's by ~1e-6 of the field).
SCENARIO_VERSION = 2
SIDES = ("both", "right", "left")


def sample_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of sample ``index`` of seed ``seed`` (``SeedSequence(seed).spawn``'s
    ``index``-th child, made directly), independent of how samples are spread over tasks."""
    return np.random.default_rng(np.random.SeedSequence(entropy=int(seed), spawn_key=(int(index),)))


@dataclass(frozen=True, eq=False)
class Anatomy:
    """What the scenarios need to know of one fine model.

    Attributes
    ----------
    centroids : ndarray of shape (n_elems, 3)
    nodes : ndarray of shape (n_nodes, 3)
    elems : ndarray of shape (n_elems, 4)
    lungs : dict of str to ndarray
        ``"right"`` / ``"left"``: element indices of each lung.
    depth : ndarray of shape (n_elems,)
        Lung depth along gravity, 0 non-dependent to 1 dependent (0 outside the lungs).
    heart : ndarray or None
        Elements of a region named ``heart``.
    reference : ndarray of shape (n_elems,)
        Reference conductivity per element (S/m): the model's tissue table by region.
    cem_electrodes : ndarray of int
        Electrodes whose contact impedance can change (complete-electrode ones).
    z_contact : ndarray of shape (n_elec,)
        Nominal contact impedances (real part), ohm m^2.
    conductivities : dict of str to float
        The tissue table the reference comes from (:func:`meshgen.conductivity.conductivities`
        names, S/m).
    """

    centroids: np.ndarray
    nodes: np.ndarray
    elems: np.ndarray
    lungs: dict[str, np.ndarray]
    depth: np.ndarray
    heart: np.ndarray | None
    reference: np.ndarray
    cem_electrodes: np.ndarray
    z_contact: np.ndarray
    conductivities: dict[str, float] = field(default_factory=lambda: dict(GABRIEL_1996))

    @classmethod
    def of(
        cls,
        fwd: ForwardModel,
        cem_electrodes: np.ndarray | None = None,
        conductivities: Mapping[str, float] | None = None,
    ) -> Anatomy:
        """The anatomy of a model built by thoraxmesh (regions ``right_lung``, ``left_lung``,
        optionally ``heart``, ``great_vessels`` and ``bone``).

        Parameters
        ----------
        fwd : ForwardModel
        cem_electrodes : ndarray of int, optional
            Electrodes whose contact impedance may change (default: those with faces).
        conductivities : mapping of str to float, optional
            Overrides of the tissue table (:data:`meshgen.conductivity.GABRIEL_1996` names,
            S/m), e.g. a build's ``conductivities.json``
            (:func:`eidors_bridge.pipeline.simulate.model_conductivities`); the reference
            frame takes each region's value (lungs ``right_lung`` / ``left_lung``, other
            regions by the tissue in their name, the rest ``soft_tissue``).

        Raises
        ------
        FormatError
            The model has no lung regions.
        ConductivityError
            A value of ``conductivities`` that cannot be used.
        """
        table = conductivity_table(conductivities, "model conductivities")
        cen = fwd.nodes[fwd.elems].mean(axis=1)
        regions = {k.lower(): np.asarray(v, dtype=np.int64) for k, v in fwd.regions.items()}
        lungs = {
            side: np.concatenate([v for k, v in regions.items() if "lung" in k and side in k])
            for side in ("right", "left")
            if any("lung" in k and side in k for k in regions)
        }
        if not lungs:
            raise FormatError(
                f"fwd_model {fwd.name!r} has no lung regions (right_lung / left_lung; it has "
                f"{', '.join(fwd.regions) or 'none'}): build the model with thoraxmesh build"
            )
        ref = np.full(fwd.n_elems, table["soft_tissue"])
        for k, v in regions.items():
            if "bone" in k:
                ref[v] = table["bone"]
            elif "vessel" in k:
                ref[v] = table["great_vessels"]
        heart = regions.get("heart")
        if heart is not None and heart.size:
            ref[heart] = table["heart"]
        else:
            heart = None
        for side, e in lungs.items():
            ref[e] = table[f"{side}_lung"]
        all_lung = np.concatenate(list(lungs.values()))
        y = cen[all_lung, 1]
        span = max(float(y.max() - y.min()), 1e-12)
        depth = np.zeros(fwd.n_elems)
        depth[all_lung] = (y.max() - y) / span
        z = np.array([np.real(e.z_contact) for e in fwd.electrodes], dtype=float)
        cem = (
            np.array([i for i, e in enumerate(fwd.electrodes) if e.faces.size], dtype=np.int64)
            if cem_electrodes is None
            else np.asarray(cem_electrodes, dtype=np.int64)
        )
        return cls(cen, fwd.nodes, fwd.elems, lungs, depth, heart, ref, cem, z, table)

    def lung_elements(self, side: str) -> np.ndarray:
        """Elements of one lung, or of both (``side="both"``; a missing lung is empty)."""
        if side == "both":
            return np.concatenate(list(self.lungs.values()))
        return self.lungs.get(side, np.zeros(0, dtype=np.int64))


@dataclass(frozen=True, eq=False)
class Draw:
    """One scenario's data frame.

    Attributes
    ----------
    sigma : ndarray of shape (n_elems,)
        Fine-element conductivity of the data frame (S/m).
    z_scale : ndarray of shape (n_elec,) or None
        Factor on each electrode's contact impedance (``None``: unchanged).
    params : dict
        The drawn parameters (numbers and side names).
    """

    sigma: np.ndarray
    z_scale: np.ndarray | None
    params: dict[str, float | int | str]


@dataclass(frozen=True)
class Scenario:
    """A row of the scenario table: name, parameter ranges and the function drawing it.

    Attributes
    ----------
    name : str
    ranges : dict of str to (float, float)
        Documented range of each numeric parameter (inclusive).
    sides : tuple of str
        Sides the scenario may choose from (empty: no side).
    needs : str
        ``"heart"`` when it needs a heart region, else ``""``.
    """

    name: str
    ranges: Mapping[str, tuple[float, float]]
    make: Callable[[Anatomy, dict, np.random.Generator], Draw] = field(repr=False)
    sides: tuple[str, ...] = ()
    needs: str = ""

    def applies_to(self, anatomy: Anatomy) -> bool:
        """Whether the model has what the scenario changes."""
        if self.needs == "heart":
            return anatomy.heart is not None
        if self.name == "contact":
            return anatomy.cem_electrodes.size > 0
        return True


def _ramp(x: np.ndarray) -> np.ndarray:
    """0 below -EDGE/2, 1 above EDGE/2, linear in between (a soft layer edge)."""
    return np.clip(x / EDGE + 0.5, 0.0, 1.0)


def _breathing(a: Anatomy, p: dict, rng: np.random.Generator) -> Draw:
    sigma = a.reference.copy()
    for side, share in (("right", p["right_share"]), ("left", 1.0 - p["right_share"])):
        e = a.lung_elements(side)
        w = (1.0 + p["gradient"] * (2.0 * a.depth[e] - 1.0)) * 2.0 * share
        sigma[e] *= 1.0 - p["tidal"] * p["depth_of_change"] * w
    return Draw(sigma, None, p)


def _layer(a: Anatomy, p: dict, *, dependent: bool) -> tuple[np.ndarray, np.ndarray]:
    """Lung elements of the chosen side and their layer weight in [0, 1]."""
    e = a.lung_elements(p["side"])
    d = a.depth[e]
    w = _ramp(d - (1.0 - p["thickness"])) if dependent else _ramp(p["thickness"] - d)
    return e, w


def _scaled_layer(dependent: bool) -> Callable[[Anatomy, dict, np.random.Generator], Draw]:
    def make(a: Anatomy, p: dict, rng: np.random.Generator) -> Draw:
        sigma = a.reference.copy()
        e, w = _layer(a, p, dependent=dependent)
        sigma[e] *= 1.0 + w * (p["factor"] - 1.0)
        return Draw(sigma, None, p)

    return make


def _replaced_layer(
    dependent: bool, value: Callable[[dict], float]
) -> Callable[[Anatomy, dict, np.random.Generator], Draw]:
    def make(a: Anatomy, p: dict, rng: np.random.Generator) -> Draw:
        sigma = a.reference.copy()
        e, w = _layer(a, p, dependent=dependent)
        # geometric blend across the edge: gas is four decades below lung
        sigma[e] = sigma[e] ** (1.0 - w) * value(p) ** w
        return Draw(sigma, None, p)

    return make


def _injury(a: Anatomy, p: dict, rng: np.random.Generator) -> Draw:
    sigma = a.reference.copy()
    sigma[a.lung_elements(p["side"])] *= p["factor"]
    return Draw(sigma, None, p)


def _heart(a: Anatomy, p: dict, rng: np.random.Generator) -> Draw:
    sigma = a.reference.copy()
    sigma[a.heart] *= 1.0 + p["change"]
    return Draw(sigma, None, p)


def _contact(a: Anatomy, p: dict, rng: np.random.Generator) -> Draw:
    k = min(int(p["n_electrodes"]), a.cem_electrodes.size)
    which = rng.choice(a.cem_electrodes, size=k, replace=False)
    z_scale = np.ones(a.z_contact.size)
    z_scale[which] = p["factor"]
    p = {**p, "n_electrodes": k, "electrodes": " ".join(str(int(i)) for i in np.sort(which))}
    return Draw(a.reference.copy(), z_scale, p)


def _random(a: Anatomy, p: dict, rng: np.random.Generator) -> Draw:
    # random Fourier features of exp(-|x - x'|^2 / (2 length^2)): unit variance, smooth;
    # evaluated at the nodes and averaged per element (5x fewer points than centroids).
    # The features are float32 (SIMD cosine, ~15x cheaper than float64's scalar one); their
    # rounding, ~1e-6 of a field of unit variance, is far below any amplitude drawn.
    omega = (rng.standard_normal((a.nodes.shape[1], _FEATURES)) / p["length"]).astype(np.float32)
    phase = rng.uniform(0.0, 2.0 * np.pi, _FEATURES).astype(np.float32)
    amp = rng.standard_normal(_FEATURES).astype(np.float32)
    arg = np.ascontiguousarray(a.nodes, dtype=np.float32) @ omega
    arg += phase
    np.cos(arg, out=arg)
    f_nodes = (arg @ amp).astype(np.float64) * np.sqrt(2.0 / _FEATURES)
    f = f_nodes[a.elems].mean(axis=1)
    return Draw(a.reference * np.exp(p["amplitude"] * f), None, p)


#: The scenario table (see the module notes for what each does).
SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            "breathing",
            {
                "tidal": (0.0, 1.0),
                "depth_of_change": (0.15, 0.35),
                "gradient": (-0.6, 0.6),
                "right_share": (0.4, 0.6),
            },
            _breathing,
        ),
        Scenario(
            "atelectasis",
            {"thickness": (0.1, 0.5), "factor": (1.5, 3.0)},
            _scaled_layer(dependent=True),
            SIDES,
        ),
        Scenario(
            "overdistension",
            {"thickness": (0.1, 0.4), "factor": (0.5, 0.8)},
            _scaled_layer(dependent=False),
            SIDES,
        ),
        Scenario(
            "pneumothorax",
            {"thickness": (0.05, 0.25)},
            _replaced_layer(False, lambda p: GAS),
            ("right", "left"),
        ),
        Scenario(
            "effusion",
            {"thickness": (0.05, 0.3), "fluid": (1.2, 1.8)},
            _replaced_layer(True, lambda p: p["fluid"]),
            ("right", "left"),
        ),
        Scenario("injury", {"factor": (1.3, 2.5)}, _injury, ("right", "left")),
        Scenario("heart", {"change": (-0.15, 0.15)}, _heart, needs="heart"),
        Scenario("contact", {"n_electrodes": (1, 4), "factor": (0.5, 5.0)}, _contact),
        Scenario("random", {"length": (0.02, 0.08), "amplitude": (0.05, 0.3)}, _random),
    )
}


def check_scenarios(names: Sequence[str]) -> tuple[str, ...]:
    """The scenario names, checked (duplicates dropped, order kept).

    Raises
    ------
    FormatError
        An unknown name or none at all.
    """
    out = tuple(dict.fromkeys(names))
    bad = [n for n in out if n not in SCENARIOS]
    if bad or not out:
        raise FormatError(
            f"scenario {', '.join(bad) or '(none)'}: choose from {', '.join(SCENARIOS)}"
        )
    return out


def choose_scenario(rng: np.random.Generator, names: Sequence[str]) -> str:
    """One of ``names``, uniformly."""
    return str(names[int(rng.integers(len(names)))])


def draw(name: str, anatomy: Anatomy, rng: np.random.Generator) -> Draw:
    """Draw the parameters of scenario ``name`` from its ranges and make its data frame."""
    s = SCENARIOS[name]
    p: dict[str, float | int | str] = {}
    for k, (lo, hi) in s.ranges.items():
        if isinstance(lo, int) and isinstance(hi, int):
            p[k] = int(rng.integers(lo, hi + 1))
        else:
            p[k] = float(rng.uniform(lo, hi))
    if s.sides:
        p["side"] = str(s.sides[int(rng.integers(len(s.sides)))])
    return s.make(anatomy, p, rng)
