"""The ``icm3d`` command: global options and the subcommands, one module each.

Only typer and rich are imported here; each command imports torch/open3d inside its body, so
``icm3d --help`` stays fast.
"""

from __future__ import annotations

import os
import sys
from typing import Annotated

import typer

from icm3d_cli import __version__
from icm3d_cli.allocator import keep_freed_memory
from icm3d_cli.errors import EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated
from icm3d_cli.signals import sigterm_seen, terminate_on_sigterm
from icm3d_cli.cli import console
from icm3d_cli.cli.console import EXIT_CODES_HELP
from icm3d_cli.cli.convert import convert
from icm3d_cli.cli.evaluate import evaluate
from icm3d_cli.cli.export import export
from icm3d_cli.cli.info import info
from icm3d_cli.cli.segment import segment
from icm3d_cli.cli.synth import synth
from icm3d_cli.cli.train import train

app = typer.Typer(
    name="icm3d",
    help="Split 3D point clouds into object instances with ICM-3D (Chu et al., RA-L 2021).",
    epilog=EXIT_CODES_HELP,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",  # reflows docstring paragraphs instead of keeping their line breaks
    context_settings={"help_option_names": ["-h", "--help"]},
)

for command in (segment, train, evaluate, export, info, convert, synth):
    # `icm3d train` alone would start an hour-long run of the default config: it shows the help
    app.command(epilog=EXIT_CODES_HELP, no_args_is_help=command is train)(command)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"icm3d {__version__}")
        raise typer.Exit()


@app.callback()
def main_options(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="More log output, and tracebacks on errors.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Only errors on stderr.")] = False,
    device: Annotated[str, typer.Option("--device", help="auto, cpu, cuda or cuda:N.")] = "auto",
    threads: Annotated[int | None, typer.Option("--threads", help="CPU threads for the network (default: all cores for train and export, 1 for segment and evaluate, whose per-window work is small: use --workers for more files at once).")] = None,
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")] = False,
) -> None:
    """Global options, placed before the subcommand: icm3d --quiet segment scans/ (--verbose and
    --quiet are also understood after it)."""
    console.configure(verbose, quiet, device, threads)


GLOBAL_FLAGS = ("--verbose", "-v", "--quiet", "-q")
GLOBAL_VALUE_OPTIONS = ("--device", "--threads")


def hoist_global_flags(args: list[str]) -> list[str]:
    """``args`` with the global on/off flags (``--verbose``, ``--quiet``) that were typed after the
    subcommand moved in front of it, so ``icm3d segment x.ply --verbose`` works as ``icm3d
    --verbose segment x.ply``. No subcommand has options of these names, and they take no value,
    so moving them changes nothing else; anything after ``--`` stays where it is."""
    end = args.index("--") if "--" in args else len(args)
    command, i = None, 0
    while i < end:  # the subcommand: the first word that is not a global option or its value
        if args[i] in GLOBAL_VALUE_OPTIONS:
            i += 2
            continue
        if not args[i].startswith("-"):
            command = i
            break
        i += 1
    if command is None:
        return list(args)
    late = {i for i in range(command + 1, end) if args[i] in GLOBAL_FLAGS}
    moved = [args[i] for i in sorted(late)]
    rest = [a for i, a in enumerate(args) if i not in late]
    return rest[:command] + moved + rest[command:]


def main() -> None:
    sys.argv[1:] = hoist_global_flags(sys.argv[1:])
    # Before torch loads: OpenMP threads that spin while waiting make torch many times slower as
    # soon as another process uses the cores (measured: 1M points in 152 s instead of 30 s).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    # glibc would hand each forward's multi-MB buffers back to the system and page-fault them in
    # again on the next block (a quarter of the network's time; see icm3d_cli/allocator.py)
    keep_freed_memory()
    tolerant_stdout()
    click_error, help_error = _click_errors()
    try:
        terminate_on_sigterm()  # kill / a cluster's time limit: train saves `last`, a batch stops cleanly
        result = app(standalone_mode=False)
        code = result if isinstance(result, int) else 0
    except SystemExit as e:
        code = e.code
    except (Terminated, typer.Abort):  # an interrupt before the command's own handling, or while click parses
        code = EXIT_INTERRUPTED
    except click_error as e:
        if help_error is not None and isinstance(e, help_error):  # `icm3d` alone: the help, as before
            e.show()
            _exit(e.exit_code)
        _exit(_usage_error(e))  # an option mistake: one line, as every other error
    if code == EXIT_INTERRUPTED and sigterm_seen():  # typer exits 130 for any interrupt while it parses
        console.error_line("terminated (SIGTERM)")
        code = EXIT_TERMINATED
    _exit(code)


def tolerant_stdout() -> None:
    """Results printed to a stdout whose encoding cannot hold every character (Windows writes a
    redirected stdout in the locale's code page, cp1252: a Japanese file name in an ``info``
    table) show it escaped instead of failing the command; a UTF-8 stdout is left as it is."""
    encoding = (getattr(sys.stdout, "encoding", None) or "").lower().replace("-", "").replace("_", "")
    if encoding != "utf8" and hasattr(sys.stdout, "reconfigure"):
        try:
            sys.stdout.reconfigure(errors="backslashreplace")
        except (ValueError, OSError):  # a stream that cannot change (closed, or not a text file)
            pass


def _release_multiprocessing() -> None:
    """Run multiprocessing's finalisers as an ordinary exit would: queues and locks of spawned
    helpers give their semaphores back, so the resource tracker does not warn of them "leaked"
    after ``os._exit``."""
    if "multiprocessing" not in sys.modules:
        return
    try:
        from multiprocessing import util

        # private, but unchanged since Python 2.6 (checked against 3.11's multiprocessing/util.py):
        # the finalisers of exit priority 0 and up, what multiprocessing's exit handler runs first
        util._run_finalizers(0)
    except Exception:  # noqa: BLE001 (best effort; the exit goes on)
        pass


def _click_errors() -> tuple[type[Exception], type[Exception] | None]:
    """The parser's error base class and its "no arguments: show the help" error: click's, or the
    copy of click that newer typer versions carry (found from ``typer.BadParameter``)."""
    base = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")
    return base, getattr(sys.modules[base.__module__], "NoArgsIsHelpError", None)


def _usage_error(error) -> int:
    """Print a command-line parsing error as one line (not click's usage block) and return its code."""
    ctx = getattr(error, "ctx", None)
    where = f" (see {ctx.command_path} --help)" if ctx is not None and ctx.command_path else ""
    console.error_line(error.format_message() + where)
    return error.exit_code


def _exit(code: object) -> None:
    """Exit with ``code`` as ``sys.exit`` would; once torch is loaded, without tearing the
    interpreter down. Every output is written and closed by then (atomic writes, helper
    processes shut down); the teardown only frees memory the system takes back anyway, and
    with torch loaded it costs 0.7-1 s (``python -c "import torch"``: 2.4-2.5 s, with
    ``os._exit(0)`` after the import: 1.4-1.9 s)."""
    import logging

    if "torch" not in sys.modules:
        sys.exit(code)
    if code is None:
        status = 0
    elif isinstance(code, int):
        status = code
    else:  # sys.exit("message") prints the message and exits with 1
        print(code, file=sys.stderr)
        status = 1
    logging.shutdown()
    _release_multiprocessing()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (``icm3d ... | head``) or stream
            pass
    os._exit(status)
