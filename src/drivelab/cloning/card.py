"""``model.json``, the model card of a trained PilotNet folder, as a typed record.

Every reader of a model folder goes through :meth:`ModelCard.read`, so a damaged or foreign
file fails in one place with one line naming the file and what is wrong.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from drivelab.data.commands import COMMANDS
from drivelab.data.preprocess import PreprocessConfig
from drivelab.data.udacity import read_json_object
from drivelab.errors import FileFormatError
from drivelab.sim.camera import CameraConfig

MODEL_FORMAT = "drivelab-pilotnet"
MODEL_FORMAT_VERSION = 1  #: version 1: drivelab 0.1 (the first release); still the current one
CARD_NAME = "model.json"
WEIGHTS_NAME = "model.safetensors"


@dataclass(frozen=True)
class ModelCard:
    path: str
    format_version: int
    outputs: int  #: 1 (steering) or 2 (steering, throttle)
    label: str  #: "steering" or "curvature"
    preprocess: PreprocessConfig
    camera: dict | None  #: the center camera the model was trained on (CameraConfig fields), if known
    raw: dict = field(repr=False)
    #: 1, or one head per route command (``architecture.branches``; a card without the field has one)
    branches: int = 1
    commands: tuple[str, ...] = ()  #: the branches' commands in order (``architecture.commands``), for a branched model

    @classmethod
    def read(cls, path: str | os.PathLike[str]) -> ModelCard:
        raw = read_json_object(path, "drivelab model card")
        fmt = raw.get("format")
        if fmt != MODEL_FORMAT:
            raise FileFormatError(path, f"not a drivelab PilotNet model card: field 'format' is {fmt!r}, expected {MODEL_FORMAT!r}")
        version = raw.get("format_version")
        if not isinstance(version, int) or version < 1:
            raise FileFormatError(path, f"field 'format_version' must be an integer >= 1, got {version!r}")
        if version > MODEL_FORMAT_VERSION:
            raise FileFormatError(
                path,
                f"written by a newer drivelab (model format version {version}; this drivelab reads versions "
                f"up to {MODEL_FORMAT_VERSION}): upgrade drivelab",
            )
        try:
            arch = raw["architecture"]
            outputs = int(arch["outputs"])
            label = raw["label"]
            preprocess = PreprocessConfig.from_dict(raw["preprocess"])
        except (KeyError, TypeError, ValueError) as e:
            raise FileFormatError(
                path, f"model format version {version}: a required field is missing or invalid ({type(e).__name__}: {e})"
            ) from None
        if outputs not in (1, 2):
            raise FileFormatError(path, f"field 'architecture.outputs' must be 1 or 2, got {outputs}")
        branches, commands = _branches(path, arch)
        if label not in ("steering", "curvature"):
            raise FileFormatError(path, f"field 'label' must be 'steering' or 'curvature', got {label!r}")
        camera = raw.get("camera")
        if camera is not None:
            try:
                CameraConfig(**camera)  # the fields a driver compares against its rig
            except (TypeError, ValueError) as e:
                raise FileFormatError(path, f"field 'camera' must be a center camera's settings or null ({e})") from None
        return cls(os.fspath(path), version, outputs, label, preprocess, camera, raw, branches, commands)


def _branches(path: str | os.PathLike[str], arch: dict) -> tuple[int, tuple[str, ...]]:
    """``architecture.branches`` (default 1: the cards before command-conditioned models) and its commands."""
    branches = arch.get("branches", 1)
    if branches == 1:
        return 1, ()
    if branches != len(COMMANDS) or isinstance(branches, bool):
        raise FileFormatError(path, f"field 'architecture.branches' must be 1 or {len(COMMANDS)} (one per route command), got {branches!r}")
    commands = arch.get("commands")
    if commands != list(COMMANDS):
        raise FileFormatError(
            path, f"field 'architecture.commands' must list the branches' commands {list(COMMANDS)} in this order, got {commands!r}"
        )
    return branches, COMMANDS


def is_model_folder(path: Path) -> bool:
    """A folder with a model card (a damaged one counts: loading it then says what is wrong)."""
    card = path / CARD_NAME
    if not card.is_file():
        return False
    try:
        return ModelCard.read(card) is not None
    except FileFormatError as e:
        return "not a drivelab PilotNet model card" not in e.problem
