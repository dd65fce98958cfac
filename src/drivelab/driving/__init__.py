"""Driving and evaluation: the drive loop, its parts, the intervention rule and the evaluator of any pilot."""

from drivelab.driving.evaluate import Evaluation, evaluate, plot_summary, plot_trajectory, table, write_json
from drivelab.driving.interventions import InterventionRule, autonomy
from drivelab.driving.loop import BasePart, DriveLoop, DriveResult, Part, Step, drive
from drivelab.driving.parts import ExpertLabelPart, RecorderPart, VideoPart
from drivelab.driving.pilots import ExpertPilot, PilotKind, PilotOptions, PilotSpec, pilot_kinds, pilot_spec, register_pilot_kind
from drivelab.driving.record import record

__all__ = [
    "BasePart",
    "DriveLoop",
    "DriveResult",
    "Evaluation",
    "ExpertLabelPart",
    "ExpertPilot",
    "InterventionRule",
    "Part",
    "PilotKind",
    "PilotOptions",
    "PilotSpec",
    "RecorderPart",
    "Step",
    "VideoPart",
    "autonomy",
    "drive",
    "evaluate",
    "pilot_kinds",
    "pilot_spec",
    "plot_summary",
    "plot_trajectory",
    "record",
    "register_pilot_kind",
    "table",
    "write_json",
]
