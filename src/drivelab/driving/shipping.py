"""Pilot and perception folders shipped to where an episode runs: packed once, put in Ray's object store, unpacked once
per machine.

A recipe with a ``path`` (a :class:`~drivelab.driving.pilots.PilotSpec`, a perception's) is replaced by a
:class:`Shipped` one. What is packed is the pilot kind's bundle (:attr:`~drivelab.driving.pilots.PilotKind.bundle`:
an RL run for its ``best/``, without its replay buffer and optimizer moments), else the folder itself.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from drivelab._bundle import pack_folder, unpack_folder
from drivelab.driving.episodes import Episode
from drivelab.driving.pilots import PilotSpec, pilot_kinds


def bundle_of(recipe: Any) -> tuple[Path, tuple[str, ...]]:
    """(the folder to pack, file names to leave out) for a recipe's ``path``: its kind's bundle, else the folder."""
    if isinstance(recipe, PilotSpec) and recipe.path is not None:
        kind = pilot_kinds().get(recipe.kind)
        if kind is not None and kind.bundle is not None:
            return kind.bundle(Path(recipe.path))
    return Path(recipe.path), ()


@dataclass(frozen=True)
class Shipped:
    """A recipe whose folder (its ``path`` field) travels through Ray's object store: unpacked where it is built."""

    recipe: Any
    digest: str
    blob: Any  #: a Ray ObjectRef of the packed folder
    inside: str = "."  #: the recipe's folder within the packed one (an RL run's ``best``: the run is packed)

    @property
    def cache_key(self) -> tuple[str, str, Any]:
        """The same folder's contents, the same place in it, the same options: the same pilot (a run's ``best`` and
        ``checkpoint`` share a digest)."""
        return self.digest, self.inside, replace(self.recipe, path=None)

    @property
    def label(self) -> str:
        return self.recipe.label

    @property
    def options(self) -> Any:
        return getattr(self.recipe, "options", None)

    def build(self) -> Any:
        import ray

        path = unpack_folder(ray.get(self.blob), self.digest) / self.inside
        return replace(self.recipe, path=str(path)).build()


def _has_folder(recipe: object) -> bool:
    try:
        return any(f.name == "path" for f in fields(recipe)) and getattr(recipe, "path", None) is not None  # type: ignore[arg-type]
    except TypeError:  # not a dataclass
        return False


def ship_folders(episodes: Sequence[Episode], put: Callable[[bytes], Any]) -> list[Episode]:
    """The episodes with each folder recipe (pilot, estimator) replaced by a :class:`Shipped` one; each folder is packed
    and put once."""
    shipped: dict[tuple[str, Any], Shipped] = {}

    def ship(recipe: Any) -> Any:
        if not _has_folder(recipe):
            return recipe
        key = (os.path.abspath(recipe.path), recipe)
        if key not in shipped:
            root, leave_out = bundle_of(recipe)
            blob = pack_folder(root, leave_out)
            inside = os.path.relpath(os.path.abspath(recipe.path), os.path.abspath(root))
            shipped[key] = Shipped(recipe, hashlib.sha256(blob).hexdigest(), put(blob), inside)
        return shipped[key]

    return [replace(e, pilot=ship(e.pilot), estimator=ship(e.estimator)) for e in episodes]
