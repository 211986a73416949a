"""The CLI's last line of defence (``console.report_errors``): exit codes of what escapes a command."""

from __future__ import annotations

import pytest
import typer

from icm3d_cli.cli.console import caused_by_interrupt, report_errors


def _import_interrupted() -> None:
    """What a Ctrl-C inside a C extension's module init looks like (Open3D's pybind: ImportError
    raised from the KeyboardInterrupt)."""
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as e:
        raise ImportError("initialization failed") from e


def _bug() -> None:
    try:
        raise ValueError("inner")
    except ValueError:
        raise RuntimeError("outer")  # noqa: B904 - an implicit context, no interrupt in it


@pytest.mark.parametrize(("body", "code", "line"), [
    (_import_interrupted, 130, "error: interrupted"),
    (lambda: (_ for _ in ()).throw(KeyboardInterrupt()), 130, "error: interrupted"),
    (_bug, 1, "error: internal error: RuntimeError: outer"),
])
def test_interrupts_exit_130_even_inside_an_import_and_bugs_exit_1(body, code, line, capsys):
    with pytest.raises(typer.Exit) as exit_info:
        with report_errors():
            body()
    assert exit_info.value.exit_code == code
    assert line in capsys.readouterr().err.replace("\n", " ")


def test_caused_by_interrupt_follows_causes_and_contexts_and_stops_on_cycles():
    with pytest.raises(ImportError) as info:
        _import_interrupted()
    assert caused_by_interrupt(info.value)
    with pytest.raises(RuntimeError) as info:
        _bug()
    assert not caused_by_interrupt(info.value)
    a, b = ValueError("a"), ValueError("b")
    a.__context__, b.__context__ = b, a
    assert not caused_by_interrupt(a)


def test_sigterm_is_one_shot_and_deferred_around_a_critical_step():
    import os
    import signal

    from icm3d_cli.errors import Terminated
    from icm3d_cli.signals import interrupts_deferred, terminate_on_sigterm

    before = signal.getsignal(signal.SIGTERM)
    before_int = signal.signal(signal.SIGINT, signal.default_int_handler)  # a background job inherits SIGINT ignored
    try:
        terminate_on_sigterm()
        ran = []
        with pytest.raises(Terminated):
            with interrupts_deferred():
                os.kill(os.getpid(), signal.SIGTERM)
                ran.append("the whole step")  # not cut short
        assert ran == ["the whole step"]
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN  # a second SIGTERM cannot break the save
        with pytest.raises(KeyboardInterrupt):
            with interrupts_deferred():
                os.kill(os.getpid(), signal.SIGINT)
                ran.append("again")
        assert ran[-1] == "again"
    finally:
        signal.signal(signal.SIGTERM, before)
        signal.signal(signal.SIGINT, before_int)
        from icm3d_cli.signals import _SIGTERM_SEEN

        _SIGTERM_SEEN.clear()  # this process has not been terminated, for the tests that follow


def test_a_sigterm_inside_an_import_is_reported_as_sigterm():
    from icm3d_cli.cli.console import report_errors
    from icm3d_cli.errors import EXIT_TERMINATED, Terminated

    with pytest.raises(typer.Exit) as info:
        with report_errors():
            try:
                raise Terminated()
            except Terminated as e:
                raise ImportError("initialization failed") from e
    assert info.value.exit_code == EXIT_TERMINATED


def test_a_sigterm_while_typer_parses_exits_143(monkeypatch):
    """typer turns any interrupt during its parsing into exit 130; the CLI tells SIGTERM's apart."""
    import signal

    from icm3d_cli.cli import app as app_module
    from icm3d_cli.signals import _SIGTERM_SEEN

    _SIGTERM_SEEN.clear()
    codes = []
    monkeypatch.setattr(app_module, "_exit", codes.append)
    monkeypatch.setattr(app_module, "app", lambda standalone_mode: 130)  # what typer returns then
    before = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(app_module.sys, "argv", ["icm3d", "info"])
    try:
        app_module.main()
        assert codes == [130]  # a Ctrl-C
        monkeypatch.setattr("icm3d_cli.signals._SIGTERM_SEEN", [signal.SIGTERM])
        app_module.main()
        assert codes == [130, 143]
    finally:
        signal.signal(signal.SIGTERM, before)
        _SIGTERM_SEEN.clear()
