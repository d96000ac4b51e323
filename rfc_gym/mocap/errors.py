"""Errors raised while reading motion-capture data."""

from __future__ import annotations

import os


class MocapFormatError(ValueError):
    """A malformed ASF or AMC file. The message names the file and the 1-based line number.

    :ivar path: the file that failed to parse.
    :ivar line: 1-based line number of the offending line (0 when the problem is the file as a
        whole, e.g. an empty file or a missing section).
    """

    def __init__(self, path: str | os.PathLike, line: int, problem: str):
        self.path = str(path)
        self.line = int(line)
        self.problem = problem
        where = f"{self.path}:{self.line}" if self.line > 0 else self.path
        super().__init__(f"{where}: {problem}")


class DataNotFoundError(FileNotFoundError):
    """A CMU file is missing from every place rfc_gym looks, and could not be downloaded."""
