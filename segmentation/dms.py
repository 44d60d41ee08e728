"""The Dense Material Segmentation (DMS) dataset's label taxonomy.

Copied from the dataset's ``taxonomy.json`` (Upchurch and Niu, "A Dense Material Segmentation Dataset for Indoor
and Outdoor Scene Parsing", ECCV 2022): a label value is an index into ``DMS_NAMES`` and ``DMS_SHORTNAMES``;
``DMS_SEMANTIC_LABELS`` lists the values that are material classes.
"""
from __future__ import annotations

DMS_NAMES: tuple[str, ...] = (
    'No label', 'Animal skin', 'Bone/teeth/horn', 'Brickwork', 'Cardboard', 'Carpet/rug', 'Ceiling tile', 'Ceramic',
    'Chalkboard/blackboard', 'Clutter', 'Concrete', 'Cork/corkboard', 'Engineered stone', 'Fabric/cloth',
    'Fiberglass wool', 'Fire', 'Foliage', 'Food', 'Fur', 'Gemstone/quartz', 'Glass', 'Hair', 'I cannot tell', 'Ice',
    'Leather', 'Liquid, non-water', 'Metal', 'Mirror', 'Not on list', 'Paint/plaster/enamel', 'Paper', 'Pearl',
    'Photograph/painting', 'Plastic, clear', 'Plastic, non-clear', 'Rubber/latex', 'Sand', 'Skin/lips', 'Sky',
    'Snow', 'Soap', 'Soil/mud', 'Sponge', 'Stone, natural', 'Stone, polished', 'Styrofoam', 'Tile', 'Wallpaper',
    'Water', 'Wax', 'Whiteboard', 'Wicker', 'Wood', 'Wood, tree', 'Bad polygon', 'Multiple materials', 'Asphalt',
)

DMS_SHORTNAMES: tuple[str, ...] = (
    'none', 'hide', 'bone', 'brick', 'cardboard', 'carpet', 'ceilingtile', 'ceramic', 'chalkboard', 'clutter',
    'concrete', 'cork', 'engineeredstone', 'fabric', 'fiberglass', 'fire', 'foliage', 'food', 'fur', 'gemstone',
    'glass', 'hair', 'icannottell', 'ice', 'leather', 'liquid', 'metal', 'mirror', 'notonlist', 'paint', 'paper',
    'pearl', 'photograph', 'clearplastic', 'plastic', 'rubber', 'sand', 'skin', 'sky', 'snow', 'soap', 'soil',
    'sponge', 'stone', 'polishedstone', 'styrofoam', 'tile', 'wallpaper', 'water', 'wax', 'whiteboard', 'wicker',
    'wood', 'treewood', 'badpolygon', 'multiplematerials', 'asphalt',
)

DMS_SEMANTIC_LABELS: tuple[int, ...] = (
    1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 23, 24, 25, 26, 27, 29, 30, 31, 32,
    33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49, 50, 51, 52, 53, 56,
)

_SHORT = {n.lower(): s for n, s in zip(DMS_NAMES, DMS_SHORTNAMES)}


def dms_shortname(name: str) -> str:
    """The DMS shortname of a full DMS class name ("Wood, tree" -> "treewood"); other names come back as given."""
    return _SHORT.get(name.lower(), name)



NOT_A_MATERIAL = "not a material class (no label, unsure, not on the list, bad polygon, several materials)"

DMS_MATERIALS: dict[str, tuple[str | None, str]] = {
    # shortname: (default-library material or None, why). Reviewed class by class against the library
    # (inference/data/materials.json): a class maps to a material only where it is that kind of surface, so that
    # the material's friction prior speaks for it; a class with no such material maps to None and is dropped
    # (its probability goes to the other classes, and all-dropped pixels are uniform over the library).
    "none": (None, NOT_A_MATERIAL),
    "hide": (None, "animal skin: no leather or hide in the library"),
    "bone": (None, "bone, teeth, horn: small hard objects, nothing alike in the library"),
    "brick": ("concrete", "fired masonry, rough and cementitious like concrete"),
    "cardboard": (None, "paper fibre board: deformable, nothing alike (plywood is solid wood)"),
    "carpet": ("carpet", "the same material"),
    "ceilingtile": ("painted_wall", "painted mineral-fibre panels; the unmeasured painted-surface prior"),
    "ceramic": ("flooring", "glazed ceramic: smooth hard tile like the measured flooring"),
    "chalkboard": ("painted_wall", "a painted board, like a whiteboard; the unmeasured painted-surface prior"),
    "clutter": (None, "many small objects, not one material"),
    "concrete": ("concrete", "the same material"),
    "cork": (None, "compressible bark board: neither wood nor rubber, not measured"),
    "engineeredstone": ("flooring", "polished composite stone: smooth hard like the measured flooring"),
    "fabric": ("carpet", "textile: a woven fibre surface like carpet"),
    "fiberglass": (None, "insulation wool: not a surface to touch, nothing alike"),
    "fire": (None, "not a surface"),
    "foliage": ("grass", "leaves and plants, like the measured grass"),
    "food": (None, "varies without bound, nothing alike"),
    "fur": (None, "animal fur: no fur in the library (carpet is a pile of synthetic fibre under load)"),
    "gemstone": (None, "small hard objects, nothing alike"),
    "glass": (None, "smooth glass: its friction depends on the contact material, and no library material is glass"),
    "hair": (None, "not a surface a robot drags on"),
    "icannottell": (None, NOT_A_MATERIAL),
    "ice": ("ice", "the same material"),
    "leather": (None, "no leather in the library"),
    "liquid": (None, "a liquid is not a support surface"),
    "metal": ("metal", "the same material (unmeasured broad prior)"),
    "mirror": (None, "glass: see glass"),
    "notonlist": (None, NOT_A_MATERIAL),
    "paint": ("painted_wall", "paint, plaster, enamel: the painted-surface prior"),
    "paper": (None, "thin sheets on something else: the friction is the paper's, and no library material is"),
    "pearl": (None, "small hard objects, nothing alike"),
    "photograph": (None, "a picture on a wall: canvas or print, nothing alike"),
    "clearplastic": ("plastic", "plastic (unmeasured broad prior)"),
    "plastic": ("plastic", "the same material (unmeasured broad prior)"),
    "rubber": ("hard_rubber", "solid rubber (tyres, mats); the measured soft_rubber is foam"),
    "sand": ("pebbles", "loose granular ground: a drag shears loose grains, as on the measured pebbles"),
    "skin": (None, "people: not a surface to touch"),
    "sky": (None, "not a surface"),
    "snow": ("snow", "the same material"),
    "soap": (None, "nothing alike; slippery when wet"),
    "soil": (None, "soil and mud in one class: dry earth grips, mud is slippery; no library prior covers both"),
    "sponge": ("soft_rubber", "compliant foam: the measured soft_rubber (alias foam)"),
    "stone": ("rocks", "natural stone, like the measured rocks"),
    "polishedstone": ("flooring", "polished stone: smooth hard like the measured flooring"),
    "styrofoam": ("soft_rubber", "a cellular foam that gives under load: the library's foam, soft_rubber"),
    "tile": ("flooring", "tiles: the measured flooring"),
    "wallpaper": ("painted_wall", "a wall covering: the painted-surface prior"),
    "water": (None, "a liquid is not a support surface; the surface under it is unknown"),
    "wax": (None, "nothing alike"),
    "whiteboard": ("painted_wall", "an enamelled board: the painted-surface prior"),
    "wicker": (None, "woven cane: coarser than planed wood, not measured"),
    "wood": ("wood", "the same material"),
    "treewood": ("wood", "bark and trunks: wood"),
    "badpolygon": (None, NOT_A_MATERIAL),
    "multiplematerials": (None, NOT_A_MATERIAL),
    "asphalt": ("concrete", "a rough mineral pavement like concrete"),
}
"""Each DMS class (by shortname, all 57 label values) to the default library's material that stands for it, or
None, with the reason; the README's table is this one. ``segmentation.labels`` applies it after a library's own
names and aliases, and only where the library has the material."""


def dms_material(name: str) -> tuple[bool, str | None]:
    """Whether ``name`` (a DMS class name or shortname) is a DMS class, and the material the table maps it to."""
    short = dms_shortname(name).lower()
    if short not in DMS_MATERIALS:
        return False, None
    return True, DMS_MATERIALS[short][0]
