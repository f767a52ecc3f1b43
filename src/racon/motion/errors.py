"""Errors raised by the motion importers.

Every importer failure names the file and the problem, so a user registering an upload sees
what to fix. Importers build their whole result in memory and raise before anything is
written, so a bad file never leaves half a database behind.
"""

from __future__ import annotations

from pathlib import Path


class MotionFormatError(ValueError):
    """A motion file that cannot be imported: ``source`` names the file, ``problem`` says why."""

    def __init__(self, source: str | Path, problem: str) -> None:
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")
