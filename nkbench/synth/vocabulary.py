"""The synth benchmark's object vocabulary: 89 categories with kind, size and colours.

TravelUAV annotates 89 object categories; nkbench's procedural scenes place objects from
this fixed list. A fixed subset (:data:`UNSEEN_CATEGORIES`) is never a target in train,
test_seen or test_unseen_map; it is the target set of test_unseen_object.
"""

from __future__ import annotations

from dataclasses import dataclass

from nkbench.world.embedding import COLORS


@dataclass(frozen=True)
class Category:
    """One object category.

    Attributes:
        name: Category words as they appear in instructions.
        kind: Coarse kind (vehicle, street, structure, nature, animal, cargo, equipment).
        radius_m: Horizontal extent at medium size.
        height_m: Height at medium size.
        colors: Colours it comes in.
    """

    name: str
    kind: str
    radius_m: float
    height_m: float
    colors: tuple[str, ...]


_ANY = tuple(COLORS)
_VEH = ("red", "blue", "white", "black", "silver", "gray", "yellow", "green", "orange")
_NAT = ("green", "brown")
_ANI = ("brown", "white", "black", "gray")

_TABLE: list[tuple[str, str, float, float, tuple[str, ...]]] = [
    # vehicles
    ("car", "vehicle", 2.2, 1.5, _VEH),
    ("truck", "vehicle", 4.0, 3.5, _VEH),
    ("bus", "vehicle", 5.5, 3.2, _VEH),
    ("van", "vehicle", 2.6, 2.2, _VEH),
    ("motorcycle", "vehicle", 1.1, 1.2, _VEH),
    ("bicycle", "vehicle", 0.9, 1.1, _VEH),
    ("tractor", "vehicle", 2.2, 2.8, ("green", "red", "yellow", "blue")),
    ("forklift", "vehicle", 1.5, 2.2, ("yellow", "orange", "red")),
    ("ambulance", "vehicle", 3.0, 2.6, ("white", "yellow", "red")),
    ("fire truck", "vehicle", 4.5, 3.2, ("red", "yellow")),
    ("police car", "vehicle", 2.3, 1.5, ("white", "blue", "black")),
    ("taxi", "vehicle", 2.2, 1.5, ("yellow", "white", "black")),
    ("excavator", "vehicle", 3.5, 3.5, ("yellow", "orange")),
    ("bulldozer", "vehicle", 3.0, 3.0, ("yellow", "orange")),
    ("boat", "vehicle", 3.5, 2.0, ("white", "blue", "red")),
    ("scooter", "vehicle", 0.8, 1.1, _VEH),
    ("golf cart", "vehicle", 1.4, 1.8, ("white", "green")),
    ("camper", "vehicle", 3.5, 3.0, ("white", "silver", "brown")),
    ("helicopter", "vehicle", 6.0, 3.5, ("red", "white", "black", "blue")),
    ("airplane", "vehicle", 8.0, 4.0, ("white", "silver", "red")),
    # street furniture
    ("bench", "street", 1.0, 1.0, ("brown", "green", "black", "gray")),
    ("streetlight", "street", 0.5, 6.0, ("gray", "black", "silver")),
    ("traffic light", "street", 0.5, 4.5, ("black", "yellow", "gray")),
    ("fire hydrant", "street", 0.4, 1.0, ("red", "yellow")),
    ("mailbox", "street", 0.4, 1.3, ("blue", "red", "yellow")),
    ("phone booth", "street", 0.7, 2.5, ("red", "blue", "silver")),
    ("bus stop", "street", 2.0, 2.8, ("gray", "blue", "green")),
    ("billboard", "street", 3.0, 6.0, _ANY),
    ("kiosk", "street", 1.8, 2.8, _ANY),
    ("vending machine", "street", 0.6, 1.9, ("red", "blue", "white")),
    ("trash can", "street", 0.4, 1.0, ("green", "gray", "black", "blue")),
    ("dumpster", "street", 1.5, 1.6, ("green", "blue", "gray")),
    ("traffic cone", "street", 0.3, 0.8, ("orange",)),
    ("bollard", "street", 0.3, 1.0, ("gray", "yellow")),
    ("parking meter", "street", 0.3, 1.4, ("gray", "silver")),
    ("signpost", "street", 0.4, 3.0, ("green", "blue", "white")),
    ("barrier", "street", 1.5, 1.0, ("red", "white", "yellow")),
    ("flagpole", "street", 0.4, 8.0, ("white", "silver")),
    # structures
    ("fountain", "structure", 3.0, 2.5, ("white", "gray")),
    ("statue", "structure", 1.5, 4.0, ("gray", "white", "brown")),
    ("gazebo", "structure", 3.0, 4.0, ("white", "brown", "green")),
    ("tent", "structure", 2.5, 2.5, ("orange", "green", "blue", "red", "yellow")),
    ("shed", "structure", 2.5, 3.0, ("red", "brown", "gray", "white")),
    ("garage", "structure", 3.5, 3.2, ("white", "gray", "brown")),
    ("water tank", "structure", 2.5, 4.0, ("white", "blue", "gray")),
    ("shipping container", "structure", 3.5, 2.6, ("red", "blue", "green", "orange", "gray")),
    ("playground slide", "structure", 2.0, 2.5, ("red", "yellow", "blue")),
    ("swing set", "structure", 2.5, 2.5, ("red", "blue", "yellow")),
    ("picnic table", "structure", 1.2, 0.9, ("brown", "green")),
    ("umbrella", "structure", 1.5, 2.5, ("red", "blue", "white", "yellow")),
    ("antenna", "structure", 0.8, 9.0, ("gray", "red", "white")),
    ("well", "structure", 1.2, 1.2, ("gray", "brown")),
    ("satellite dish", "structure", 1.5, 2.5, ("white", "gray")),
    ("solar panel", "structure", 2.0, 1.5, ("blue", "black")),
    ("scarecrow", "structure", 0.6, 2.0, ("brown", "yellow")),
    ("greenhouse", "structure", 4.0, 3.0, ("white", "green")),
    ("hay bale", "structure", 1.0, 1.2, ("yellow",)),
    # nature
    ("oak tree", "nature", 3.5, 10.0, _NAT),
    ("pine tree", "nature", 2.5, 12.0, _NAT),
    ("palm tree", "nature", 2.0, 9.0, _NAT),
    ("bush", "nature", 1.5, 1.8, _NAT),
    ("rock", "nature", 1.0, 1.0, ("gray", "brown")),
    ("boulder", "nature", 2.2, 2.5, ("gray", "brown")),
    ("flower bed", "nature", 2.0, 0.5, ("red", "yellow", "purple", "pink")),
    ("log pile", "nature", 1.8, 1.2, ("brown",)),
    ("tree stump", "nature", 0.6, 0.6, ("brown",)),
    # animals and people
    ("horse", "animal", 1.3, 1.7, _ANI),
    ("cow", "animal", 1.4, 1.5, _ANI),
    ("deer", "animal", 1.0, 1.5, ("brown",)),
    ("dog", "animal", 0.5, 0.6, _ANI),
    ("sheep", "animal", 0.8, 1.0, ("white", "gray", "black")),
    ("person", "animal", 0.4, 1.8, ("red", "blue", "green", "black", "white", "yellow")),
    # cargo
    ("box", "cargo", 0.6, 0.6, ("brown", "white")),
    ("barrel", "cargo", 0.5, 1.0, ("blue", "red", "yellow", "green")),
    ("crate", "cargo", 0.8, 0.8, ("brown",)),
    ("pallet", "cargo", 0.8, 0.3, ("brown",)),
    ("sandbag pile", "cargo", 1.5, 0.8, ("brown", "green")),
    ("pipe stack", "cargo", 2.5, 1.2, ("gray", "orange", "black")),
    ("tire stack", "cargo", 0.7, 1.2, ("black",)),
    # equipment
    ("ladder", "equipment", 0.6, 3.0, ("silver", "yellow")),
    ("wheelbarrow", "equipment", 0.8, 0.8, ("green", "red", "gray")),
    ("generator", "equipment", 1.0, 1.2, ("yellow", "red", "gray")),
    ("cement mixer", "equipment", 1.2, 1.8, ("orange", "yellow", "gray")),
    ("air conditioner", "equipment", 0.7, 1.0, ("white", "gray")),
    ("lawn mower", "equipment", 0.6, 0.8, ("red", "green")),
    ("drill rig", "equipment", 2.0, 6.0, ("yellow", "orange")),
    ("crane", "equipment", 3.0, 14.0, ("yellow", "orange", "red")),
    ("mobile toilet", "equipment", 0.8, 2.3, ("blue", "green", "orange")),
    ("charging station", "equipment", 0.6, 1.6, ("white", "green", "blue")),
]

CATEGORIES: tuple[Category, ...] = tuple(Category(*row) for row in _TABLE)
BY_NAME: dict[str, Category] = {c.name: c for c in CATEGORIES}

# Held out as targets for test_unseen_object (about 10 % of the vocabulary, every kind).
UNSEEN_CATEGORIES: tuple[str, ...] = (
    "ambulance",
    "golf cart",
    "helicopter",
    "phone booth",
    "parking meter",
    "fountain",
    "satellite dish",
    "scarecrow",
    "deer",
    "wheelbarrow",
)
SEEN_CATEGORIES: tuple[str, ...] = tuple(
    c.name for c in CATEGORIES if c.name not in UNSEEN_CATEGORIES
)

SIZE_SCALE = {"small": 0.75, "medium": 1.0, "large": 1.3}

# Which kinds each scene style places (weights).
STYLE_KINDS: dict[str, dict[str, float]] = {
    "city": {
        "vehicle": 4,
        "street": 4,
        "structure": 1.5,
        "nature": 1,
        "animal": 0.8,
        "cargo": 1,
        "equipment": 1.2,
    },
    "suburb": {
        "vehicle": 3,
        "street": 2,
        "structure": 2.5,
        "nature": 2.5,
        "animal": 1,
        "cargo": 0.8,
        "equipment": 1.5,
    },
    "park": {
        "vehicle": 0.8,
        "street": 1.5,
        "structure": 3,
        "nature": 4,
        "animal": 2,
        "cargo": 0.5,
        "equipment": 0.7,
    },
    "industrial": {
        "vehicle": 3,
        "street": 1,
        "structure": 2,
        "nature": 0.5,
        "animal": 0.3,
        "cargo": 4,
        "equipment": 3,
    },
    "open_terrain": {
        "vehicle": 1.5,
        "street": 0.5,
        "structure": 2.5,
        "nature": 3,
        "animal": 3,
        "cargo": 1,
        "equipment": 1,
    },
}

# Tall, distinctive structures: (name, radius_m, height range, colours).
LANDMARK_TYPES: tuple[tuple[str, float, tuple[float, float], tuple[str, ...]], ...] = (
    ("clock tower", 5.0, (35.0, 55.0), ("white", "gray", "brown")),
    ("water tower", 7.0, (30.0, 45.0), ("blue", "white", "silver")),
    ("radio mast", 3.0, (60.0, 90.0), ("red", "white")),
    ("church spire", 6.0, (35.0, 60.0), ("white", "gray", "brown")),
    ("lighthouse", 5.0, (30.0, 45.0), ("white", "red")),
    ("chimney stack", 3.5, (45.0, 80.0), ("red", "brown", "gray")),
    ("office tower", 14.0, (60.0, 95.0), ("blue", "silver", "gray", "black")),
    ("windmill", 5.0, (25.0, 35.0), ("white", "brown")),
    ("ferris wheel", 10.0, (40.0, 55.0), ("white", "red", "blue")),
    ("monument", 4.0, (25.0, 40.0), ("white", "gray")),
    ("grain silo", 7.0, (25.0, 40.0), ("silver", "gray", "green")),
    ("observation tower", 6.0, (45.0, 70.0), ("gray", "orange", "white")),
)
