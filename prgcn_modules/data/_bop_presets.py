"""BOP dataset presets (lm, lmo, ycbv): object names and the published settings
(:mod:`prgcn_modules.data.bop`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from ..errors import InputError
from .meshes import BUILTIN_MODEL_NAMES

# ---------------------------------------------------------------------------------------------
# Presets
# ---------------------------------------------------------------------------------------------

LM_OBJECT_NAMES: dict[int, str] = {
    1: "ape",
    2: "benchvise",
    3: "bowl",
    4: "camera",
    5: "can",
    6: "cat",
    7: "cup",
    8: "driller",
    9: "duck",
    10: "eggbox",
    11: "glue",
    12: "holepuncher",
    13: "iron",
    14: "lamp",
    15: "phone",
}
"""Linemod / Linemod-Occluded object names by BOP object id (all 15 meshes)."""

YCBV_OBJECT_NAMES: dict[int, str] = {
    1: "002_master_chef_can",
    2: "003_cracker_box",
    3: "004_sugar_box",
    4: "005_tomato_soup_can",
    5: "006_mustard_bottle",
    6: "007_tuna_fish_can",
    7: "008_pudding_box",
    8: "009_gelatin_box",
    9: "010_potted_meat_can",
    10: "011_banana",
    11: "019_pitcher_base",
    12: "021_bleach_cleanser",
    13: "024_bowl",
    14: "025_mug",
    15: "035_power_drill",
    16: "036_wood_block",
    17: "037_scissors",
    18: "040_large_marker",
    19: "051_large_clamp",
    20: "052_extra_large_clamp",
    21: "061_foam_brick",
}
"""YCB-Video object names by BOP object id."""


@dataclass(frozen=True)
class DatasetPreset:
    """The objects a benchmark evaluates, their names, and which ones count as symmetric.

    Attributes:
        name: preset name (``"lm"``, ``"lmo"``, ``"ycbv"``, ``"builtin"``); also the key of
            :data:`prgcn_modules.metrics.SYMMETRIC_OBJECTS` that gives the symmetric ids.
        obj_ids: BOP object ids in class-index order (``obj_index`` = position here).
        names: object name per id.
    """

    name: str
    obj_ids: tuple[int, ...]
    names: Mapping[int, str] = field(repr=False)

    @property
    def symmetric_obj_ids(self) -> frozenset[int]:
        """Symmetric object ids of this benchmark (from ``prgcn_modules.metrics``)."""
        from ..metrics import SYMMETRIC_OBJECTS

        return frozenset(SYMMETRIC_OBJECTS[self.name])


PRESETS: dict[str, DatasetPreset] = {
    # Linemod: 13 of the 15 objects, as in the literature (3 bowl and 7 cup are dropped).
    "lm": DatasetPreset("lm", (1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15), LM_OBJECT_NAMES),
    "lmo": DatasetPreset("lmo", (1, 5, 6, 8, 9, 10, 11, 12), LM_OBJECT_NAMES),
    "ycbv": DatasetPreset("ycbv", tuple(range(1, 22)), YCBV_OBJECT_NAMES),
    # the six built-in procedural objects of prgcn_modules.data.meshes (the demo's dataset)
    "builtin": DatasetPreset("builtin", tuple(BUILTIN_MODEL_NAMES), BUILTIN_MODEL_NAMES),
}
"""The dataset presets by name."""


def get_preset(name: str) -> DatasetPreset:
    """The :class:`DatasetPreset` called ``name``; :class:`InputError` lists the known ones."""
    if name not in PRESETS:
        raise InputError(f"preset must be one of {sorted(PRESETS)} or None; got {name!r}")
    return PRESETS[name]
