"""Errors that carry the exit code of the DESIGN.md contract.

The CLI turns any :class:`Icm3dError` into one line on stderr and its exit code; everything else is
a bug and shows a traceback only with ``--verbose``.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_SOME_FAILED = 1
EXIT_USAGE = 2
EXIT_BAD_INPUT = 3
EXIT_BAD_MODEL = 4
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as shells report a Ctrl-C
EXIT_TERMINATED = 143  # 128 + SIGTERM


class Icm3dError(Exception):
    """Base class: a message meant for the user and the exit code that goes with it."""

    exit_code = EXIT_USAGE

    def __init__(self, message: str, path: object | None = None) -> None:
        self.path = None if path is None else str(path)
        text = f"{self.path}: {message}" if self.path else message
        super().__init__(text)


class UsageError(Icm3dError):
    """Wrong options or arguments (exit 2)."""

    exit_code = EXIT_USAGE


class NotBuiltError(Icm3dError):
    """A command whose core does not exist yet (exit 2)."""

    exit_code = EXIT_USAGE


class InputError(Icm3dError):
    """Unreadable or invalid input: missing file, unknown format, malformed content (exit 3)."""

    exit_code = EXIT_BAD_INPUT


class OutputExistsError(Icm3dError):
    """An output file exists and ``--overwrite`` was not given (exit 2: the command line decides)."""

    exit_code = EXIT_USAGE


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, a cluster's time limit, a container's stop) taken as a Ctrl-C that must
    not wait: ``train`` saves ``last``, a batch stops without finishing its files; exit 143."""


class ModelError(Icm3dError):
    """A model folder that cannot be used: not safetensors, tampered, config/weights mismatch (exit 4)."""

    exit_code = EXIT_BAD_MODEL
