"""One table of the kinds of upright object in a world: how each is shaped, sized and hit.

Rendering, shadows, collision and placement read these rows instead of branching on names.
``shape`` picks how the renderer draws the object: ``"tree"`` (trunk sprite and canopy disc),
``"pole"`` (a lamp post with an arm over the road), ``"cone"`` (a striped triangle sprite),
``"car"`` (wheels, body and cabin boxes), ``"box"`` (one shaded box).
"""

from __future__ import annotations

from dataclasses import dataclass

from drivelab.errors import UnknownNameError


@dataclass(frozen=True)
class ObjectKind:
    name: str
    shape: str  #: how it is drawn: tree, pole, cone, car or box
    size_m: tuple[float, float, float]  #: default length, width, height (trees: 2·canopy radius, canopy radius, height)
    color: tuple[int, int, int]  #: default RGB
    collision_half_m: float | None = None  #: half side of a square collision footprint (None: the size's footprint)
    obstacle: bool = False  #: may stand on the road (a scenario's obstacle) rather than beside it


OBJECT_KINDS: dict[str, ObjectKind] = {
    k.name: k
    for k in (
        ObjectKind("tree", "tree", (4.0, 2.0, 6.0), (50, 110, 45), collision_half_m=0.25),
        ObjectKind("lamp", "pole", (0.2, 0.2, 6.0), (150, 150, 155), collision_half_m=0.12),
        ObjectKind("parked_car", "car", (4.4, 1.8, 1.5), (180, 30, 30)),
        ObjectKind("wall", "box", (6.0, 0.4, 1.3), (175, 170, 160)),
        ObjectKind("cone", "cone", (0.4, 0.4, 0.7), (250, 120, 20), obstacle=True),
        ObjectKind("box", "box", (1.0, 1.0, 0.9), (150, 110, 60), obstacle=True),
        ObjectKind("stopped_car", "car", (4.4, 1.8, 1.5), (30, 60, 160), obstacle=True),
    )
}
KIND_NAMES: tuple[str, ...] = tuple(OBJECT_KINDS)  #: index order of ``WorldObjects.kind``
OBSTACLE_KINDS: tuple[str, ...] = tuple(k.name for k in OBJECT_KINDS.values() if k.obstacle)
SHAPES = ("tree", "pole", "cone", "car", "box")


def object_kind(name: str) -> ObjectKind:
    try:
        return OBJECT_KINDS[name]
    except KeyError:
        raise UnknownNameError("object kind", name, KIND_NAMES) from None


def kind_index(name: str) -> int:
    object_kind(name)
    return KIND_NAMES.index(name)
