"""Gymnasium environments (registered as ``drivelab/...`` when :mod:`drivelab` is imported)."""

from drivelab.envs.drive import DriveEnv

__all__ = ["DriveEnv"]
