"""Mesh size presets shared by the surface and the tetrahedralisation stages.

A preset fixes the target surface edge lengths (the forward thorax and lungs, and the
coarser inverse thorax), the lung-to-skin clearance, and TetGen's per-region maximum
tet volumes and quality bounds. Sizes in millimetres / millilitres here; the meshes
themselves are in metres.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from meshgen import labels as L
from meshgen.errors import TetgenError

__all__ = ["PRESETS", "RESTORES_VOLUME", "MeshSizes", "get_sizes"]

#: Organs whose surface grows outwards, into soft tissue only (every gap kept), until it
#: encloses the volume of its labels again (:func:`meshgen.surface.extract.extract_surfaces`),
#: by at most their gap (:meth:`MeshSizes.gap_of`).
RESTORES_VOLUME: tuple[int, ...] = (L.HEART, L.GREAT_VESSELS)


@dataclass(frozen=True)
class MeshSizes:
    """Sizes of the forward and inverse meshes.

    Attributes
    ----------
    thorax_edge : float
        Target edge length (mm) of the forward thorax surface.
    lung_edge : float
        Target edge length (mm) of the lung surfaces.
    inverse_edge : float
        Target edge length (mm) of the inverse thorax surface.
    tissue_volume : float
        Maximum tet volume (mL) of soft tissue in the forward mesh.
    lung_volume : float
        Maximum tet volume (mL) inside the lungs.
    inverse_volume : float
        Maximum tet volume (mL) of the inverse mesh.
    clearance : float
        Minimum gap (mm) between a lung and the skin, and between the two lungs.
    radius_edge : float
        TetGen's radius-edge bound (``-q``).
    min_dihedral : float
        TetGen's minimum dihedral angle bound in degrees (``-q.../d``). The improvement
        pass after TetGen removes slivers by flips, collapses and smoothing at a fraction
        of the tets TetGen's own refinement spends on them (LIDC, default sizes, 2 x 16
        electrodes: about 65k tets at 15 degrees, 55k at 8, both 100 % in band after).
    sigma : float
        Gaussian smoothing of the masks (mm) before the surfaces are extracted.
    work_spacing : float
        Voxel size (mm) of the working grid the masks are block-averaged to.
    open_radius : float
        Radius (mm) of the morphological opening of the body and organ masks (removes
        parts thinner than twice this, e.g. a chin cut by the top slice). At least a
        fifth of the skin edge (body) and a quarter of the lung edge (organs) is used:
        thinner parts cannot be triangulated at those edge lengths without folding.
    close_radius : float
        Radius (mm) of the morphological closing of the body mask (fills skin folds
        narrower than twice this).
    lung_close_radius : float
        Radius (mm) of the morphological closing of each lung mask: fills crevices
        narrower than twice this (near the hilum), which would otherwise become pits of
        nearly folded triangles with flat tets in them (0 turns it off).
    electrode_ratio : float
        Electrode triangle size on the forward skin over the electrode's equivalent
        radius (0.5: a circular electrode's outline is a 13-gon; 1/3: a 19-gon). The
        skin around is graded from there to ``thorax_edge``.
    heart_edge : float
        Target edge length (mm) of the heart and great-vessel surfaces (``--regions``).
    bone_edge : float
        Target edge length (mm) of the bone surface (ribs, sternum, vertebrae).
    heart_volume : float
        Maximum tet volume (mL) inside the heart and the great vessels.
    bone_volume : float
        Maximum tet volume (mL) inside bone.
    organ_gap : float
        Minimum gap (mm) between a heart, vessel or bone surface and the skin, the lungs
        and each other. Ribs come within about 1.2 mm of the skin and touch the lungs:
        their surface is pulled back there (the lungs keep theirs), so the surfaces do
        not intersect and the tets in the gap keep their shape.
    organ_gap_ratio : float
        The gap of an organ is at least this times its edge length (:meth:`gap_of`): the
        tets between two fixed surfaces a gap apart span it with edges of the surfaces'
        length, so their aspect ratio grows as edge / gap (LIDC heart at 11 mm edges: a
        1.5 mm gap left 0.13 % of the tets above aspect 10, a 3.5 mm gap none).
    min_piece_ml : float
        Bone (and vessel) pieces smaller than this (mL) are dropped, with a log line:
        they would be a few tets each, mostly slivers.
    bone_sigma : float
        Gaussian smoothing (mm) of the bone mask (at least 0.6 voxel, like ``sigma``).
        Ribs are a few mm thick and lose volume to a wide smoothing: the phantom's bone
        mask at 3 mm voxels keeps 73 % of its volume at 3 mm, all of it at 1.5 mm.
    bone_level_shift : float
        Largest move of a bone piece's smoothed level, in units of its smoothing, that
        gives the piece back its label volume (:func:`meshgen.surface.levels.keep_piece_volumes`;
        the opening and the Gaussian took 29 % of the LIDC bone; 0 turns it off). LIDC:
        median 1.1 mm, at most 2.0 mm with the 1.5 mm smoothing (3 mm CT: 1.2, 2.1 mm).
    bone_spacing : float
        Bone as a region of the tets instead of a surface (:mod:`meshgen.tetra.bone`): the
        spacing (mm) of the lattice of points TetGen is given over the bone labels, whose
        tets are then assigned to bone by the labels until they hold the labels' volume.
        0 meshes bone as a closed surface with ``bone_edge``, ``bone_sigma`` and the gaps.
        LIDC 3 mm CT, default sizes, no electrodes: the surface kept 69 % of the bone
        labels (Dice 0.70 by volume) in 110k tets; 7 mm tets keep 99.6 % (Dice 0.83) in
        99k tets, 6 mm 99.7 % (0.84) in 122k, 8 mm 99.2 % (0.80) in 80k.
    """

    thorax_edge: float = 15.0
    lung_edge: float = 11.0
    inverse_edge: float = 22.0
    tissue_volume: float = 3.0
    lung_volume: float = 2.0
    inverse_volume: float = 9.0
    clearance: float = 4.0
    radius_edge: float = 1.4
    min_dihedral: float = 8.0
    sigma: float = 2.0
    work_spacing: float = 1.5
    open_radius: float = 2.5
    close_radius: float = 4.0
    lung_close_radius: float = 2.75
    electrode_ratio: float = 0.5
    heart_edge: float = 11.0
    bone_edge: float = 7.0
    heart_volume: float = 2.0
    bone_volume: float = 0.5
    organ_gap: float = 1.5
    organ_gap_ratio: float = 0.32
    min_piece_ml: float = 0.5
    bone_sigma: float = 1.0
    bone_level_shift: float = 1.5
    bone_spacing: float = 7.0

    def __post_init__(self) -> None:
        for name in (
            "thorax_edge", "lung_edge", "inverse_edge", "tissue_volume", "lung_volume",
            "inverse_volume", "clearance", "sigma", "work_spacing", "electrode_ratio",
            "heart_edge", "bone_edge", "heart_volume", "bone_volume", "organ_gap",
            "bone_sigma",
        ):  # fmt: skip
            value = getattr(self, name)
            if not value > 0:
                raise TetgenError(f"mesh size {name}={value!r} must be positive")
        if not 1.0 < self.radius_edge:
            raise TetgenError(
                f"radius_edge={self.radius_edge} must be above 1 "
                "(TetGen cannot guarantee less; 1.4 is the paper's value)"
            )
        if not 0.0 <= self.min_dihedral <= 20.0:
            raise TetgenError(
                f"min_dihedral={self.min_dihedral} must be in [0, 20] degrees; "
                "TetGen does not terminate reliably above 20"
            )
        if not 0.0 <= self.organ_gap_ratio <= 1.0:
            raise TetgenError(f"organ_gap_ratio={self.organ_gap_ratio!r} must be in [0, 1]")
        if not self.bone_level_shift >= 0:
            raise TetgenError(f"bone_level_shift={self.bone_level_shift!r} must be >= 0")
        if not self.bone_spacing >= 0:
            raise TetgenError(f"bone_spacing={self.bone_spacing!r} must be >= 0 (0: a surface)")
        if not self.min_piece_ml >= 0:
            raise TetgenError(f"min_piece_ml={self.min_piece_ml!r} must be >= 0")
        if not self.lung_close_radius >= 0:
            raise TetgenError(f"lung_close_radius={self.lung_close_radius!r} must be >= 0")
        finest = min(self.thorax_edge, self.lung_edge, self.heart_edge, self.bone_edge)
        if finest < 2.0 * self.work_spacing:
            raise TetgenError(
                f"surface edges of {finest} mm are finer than "
                f"twice the working grid ({self.work_spacing} mm): lower work_spacing too"
            )

    def with_(self, **changes: float) -> MeshSizes:
        """A copy with some sizes changed."""
        return replace(self, **changes)

    def edge_of(self, region: int) -> float:
        """Target surface edge length (mm) of an organ region (label value).

        >>> MeshSizes().edge_of(L.BONE), MeshSizes().edge_of(L.LEFT_LUNG)
        (7.0, 11.0)
        """
        if region in (L.HEART, L.GREAT_VESSELS):
            return self.heart_edge
        if region == L.BONE:
            return self.bone_edge
        return self.lung_edge

    def gap_of(self, region: int) -> float:
        """Gap (mm) a heart, vessel or bone surface keeps from the lungs (from each other
        organ: :meth:`pair_gap`): ``organ_gap``, or ``organ_gap_ratio`` times its edge
        when that is more.

        >>> MeshSizes().gap_of(L.HEART), MeshSizes().gap_of(L.BONE)
        (3.52, 2.24)
        """
        return round(max(self.organ_gap, self.organ_gap_ratio * self.edge_of(region)), 6)

    def pair_gap(self, region: int, other: int) -> float:
        """Gap (mm) the surface of ``region`` keeps from the smoothed mask of ``other``
        (two organs that are not lungs; each is lined against the other's mask).

        Each steps back by half of the larger gap. The heart and the great vessels, which
        touch along the valve planes, are no such pair: with both chosen they are one blood
        surface (:data:`meshgen.regions.BLOOD`; a gap between them held 17 % of the LIDC
        vessels, and no split of it kept their surfaces from crossing).

        >>> MeshSizes().pair_gap(L.HEART, L.BONE)
        1.76
        """
        return round(0.5 * max(self.gap_of(region), self.gap_of(other)), 6)

    def volume_of(self, region: int) -> float:
        """Maximum tet volume (mL) of a forward-mesh region (label value)."""
        if region == L.SOFT_TISSUE:
            return self.tissue_volume
        if region in (L.HEART, L.GREAT_VESSELS):
            return self.heart_volume
        if region == L.BONE:
            return self.bone_volume
        return self.lung_volume


PRESETS: dict[str, MeshSizes] = {
    # Fast, for tests and previews (about 30 k forward tets with 2 x 16 electrodes).
    "coarse": MeshSizes(
        thorax_edge=20.0, lung_edge=15.0, inverse_edge=30.0, tissue_volume=20.0,
        lung_volume=15.0, inverse_volume=40.0, clearance=5.0, sigma=3.0, work_spacing=3.0,
        lung_close_radius=2.5, heart_edge=15.0, bone_edge=9.0, heart_volume=15.0,
        bone_volume=4.0, organ_gap=3.0, bone_sigma=1.5, bone_spacing=9.0,
    ),
    # Paper scale: about 45-60 k forward tets, 6-9 k inverse tets (with 2 x 16 electrodes).
    "default": MeshSizes(),
    # About 250 k forward tets (the paper's Fig. 7 mesh).
    "ultra-fine": MeshSizes(
        thorax_edge=7.0, lung_edge=5.5, inverse_edge=20.0, tissue_volume=0.6,
        lung_volume=0.4, inverse_volume=8.0, clearance=3.0, work_spacing=1.2,
        min_dihedral=12.0, electrode_ratio=1.0 / 3.0, lung_close_radius=2.5,
        heart_edge=5.5, bone_edge=4.0, heart_volume=0.4, bone_volume=0.15, organ_gap=1.5,
        bone_spacing=4.0,
    ),
}  # fmt: skip


def get_sizes(preset: str | MeshSizes) -> MeshSizes:
    """The sizes of a named preset (or ``preset`` itself when it already is one)."""
    if isinstance(preset, MeshSizes):
        return preset
    try:
        return PRESETS[preset]
    except KeyError:
        raise TetgenError(
            f"unknown mesh preset {preset!r}; choose one of {sorted(PRESETS)}"
        ) from None
