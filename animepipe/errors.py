"""One exception type for bad input, so the CLI can print one clear line and exit non-zero."""

from __future__ import annotations

import os


class InputError(Exception):
    """Bad input data: names the offending file and what is wrong with it.

    The CLI prints ``error: <file>: <message>`` on one line and exits with status 2.
    """

    def __init__(self, path: str | os.PathLike | None, message: str):
        self.path = None if path is None else os.fspath(path)
        self.message = message
        super().__init__(f"{self.path}: {message}" if self.path else message)

    def __reduce__(self):
        # picklable, so that an error raised in a multiprocessing worker reaches the parent
        return (type(self), (self.path, self.message))
