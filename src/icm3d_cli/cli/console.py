"""What every command shares: global settings, the stderr console, and errors -> exit codes.

Logs, warnings and progress go to stderr; results go to stdout, so ``icm3d info --json x.ply >
out.json`` stays clean. An :class:`~icm3d_cli.errors.Icm3dError` becomes one line and its exit
code; any other exception is a bug: one line too, with the traceback only under ``--verbose``.
"""

from __future__ import annotations

import logging
import re
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import typer
from rich.console import Console

from icm3d_cli.errors import EXIT_INTERRUPTED, EXIT_SOME_FAILED, EXIT_TERMINATED, Icm3dError, NotBuiltError, Terminated

EXIT_CODES_HELP = (
    "Exit codes: 0 success; 1 some inputs failed (the others were still written); "
    "2 usage error; 3 unreadable or invalid input; 4 incompatible model; 130 Ctrl-C; 143 SIGTERM."
)
DEVICE_PATTERN = re.compile(r"^(auto|cpu|cuda(:\d+)?)$")


@dataclass
class Settings:
    """Global options, set once by the app callback."""

    verbose: bool = False
    quiet: bool = False
    device: str = "auto"
    threads: int | None = None


settings = Settings()
stderr = Console(stderr=True, soft_wrap=True, highlight=False)
stdout = Console(soft_wrap=True, highlight=False)


def configure(verbose: bool, quiet: bool, device: str, threads: int | None) -> None:
    if verbose and quiet:
        raise typer.BadParameter("--verbose and --quiet exclude each other")
    if not DEVICE_PATTERN.match(device):
        raise typer.BadParameter(f"--device must be auto, cpu, cuda or cuda:N, got {device!r}")
    if threads is not None and threads < 1:
        raise typer.BadParameter("--threads must be at least 1")
    settings.verbose, settings.quiet, settings.device, settings.threads = verbose, quiet, device, threads
    _setup_logging()


class _LineHandler(logging.Handler):
    """Log records as single unwrapped lines on the stderr console: ``warning: <message>``."""

    STYLES = {"WARNING": "yellow", "ERROR": "red", "CRITICAL": "red"}

    def emit(self, record: logging.LogRecord) -> None:
        level = record.levelname
        prefix = "" if level == "INFO" else f"{level.lower()}: "
        stderr.print(prefix + record.getMessage(), style=self.STYLES.get(level), markup=False)


def _setup_logging() -> None:
    log = logging.getLogger("icm3d")
    log.handlers.clear()
    log.addHandler(_LineHandler())
    log.setLevel(logging.DEBUG if settings.verbose else logging.ERROR if settings.quiet else logging.INFO)
    log.propagate = False


# Inference (segment, evaluate --model) runs one window at a time: its operations are small, and
# on the 2-core development machine one torch thread segmented a 1M-point room in 14.3-14.7 s
# against 20.9-21.2 s with two (docs/BENCHMARKS.md). More cores serve more files (--workers).
INFERENCE_THREADS = 1


def configure_torch(default: int | None = None) -> None:
    """Apply ``--threads`` to torch, else ``default`` (None: torch's own, all cores); commands
    call this after importing torch."""
    threads = settings.threads or default
    if threads:
        import torch

        torch.set_num_threads(threads)


def info(message: str) -> None:
    if not settings.quiet:
        stderr.print(message, markup=False)


def warn(message: str) -> None:
    stderr.print(f"warning: {message}", style="yellow", markup=False)


def error_line(message: str) -> None:
    stderr.print(f"error: {message}", style="red", markup=False)


@contextmanager
def report_errors() -> Iterator[None]:
    """Run a command body: known errors -> one line + their exit code; bugs -> one line + exit 1."""
    try:
        yield
    except typer.Exit:
        raise
    except Icm3dError as e:
        if settings.verbose:
            stderr.print(traceback.format_exc(), markup=False)
        error_line(str(e))
        raise typer.Exit(e.exit_code) from None
    except Terminated:
        error_line("terminated (SIGTERM)")
        raise typer.Exit(EXIT_TERMINATED) from None
    except KeyboardInterrupt:
        error_line("interrupted")
        raise typer.Exit(EXIT_INTERRUPTED) from None
    except Exception as e:  # noqa: BLE001 - the last line of defence
        if settings.verbose:
            stderr.print(traceback.format_exc(), markup=False)
        cause = caused_by_interrupt(e)  # Ctrl-C inside a C extension's import comes out as its ImportError
        if cause is not None:
            terminated = isinstance(cause, Terminated)
            error_line("terminated (SIGTERM)" if terminated else "interrupted")
            raise typer.Exit(EXIT_TERMINATED if terminated else EXIT_INTERRUPTED) from None
        error_line(f"internal error: {type(e).__name__}: {e} (rerun with --verbose for details)")
        raise typer.Exit(EXIT_SOME_FAILED) from None


def caused_by_interrupt(error: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt (or SIGTERM's :class:`Terminated`) in ``error``'s chain of causes
    and contexts, if there is one."""
    seen: set[int] = set()
    cause: BaseException | None = error
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return cause
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return None


def not_built(command: str, issue: str) -> None:
    """Commands whose core is not built yet say so and exit 2: no fake output."""
    raise NotBuiltError(f"'icm3d {command}' is not built yet ({issue}); nothing was done")


