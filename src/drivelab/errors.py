"""The project's exception types. Every message names the thing (file, row, field) and what was expected.

They subclass the built-in types callers already catch (``ValueError``, ``FileNotFoundError``),
so ``except ValueError`` keeps working; the command line prints them as one line.
"""

from __future__ import annotations

import os


class DrivelabError(Exception):
    """Base of drivelab's own errors."""


class ConfigError(DrivelabError, ValueError):
    """A configuration field with an invalid value (the message names the field and the valid values)."""


class UnknownNameError(ConfigError, KeyError):
    """A name that is not in a registry (pilot kind, agent, scenario, camera); the message lists the valid ones."""

    def __init__(self, what: str, name: object, valid: list[str] | tuple[str, ...]) -> None:
        super().__init__(f"unknown {what} {name!r}; valid: {', '.join(map(str, valid))}")

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class FileFormatError(DrivelabError, ValueError):
    """A file that exists but cannot be used: ``path: what is wrong``."""

    def __init__(self, path: str | os.PathLike[str], problem: str) -> None:
        self.path, self.problem = os.fspath(path), problem
        super().__init__(f"{self.path}: {problem}")


class MissingFileError(DrivelabError, FileNotFoundError):
    """A file or folder that should be there and is not: ``path: what was expected``."""

    def __init__(self, path: str | os.PathLike[str], problem: str) -> None:
        self.path, self.problem = os.fspath(path), problem
        super().__init__(f"{self.path}: {problem}")

    def __str__(self) -> str:
        return f"{self.path}: {self.problem}"


class IncompatibleModelError(DrivelabError, ValueError):
    """A model (or checkpoint) that does not fit what it is asked to do: another camera, preprocessing or observation space."""
