"""How every command-line tool ends: one line on stderr and a fixed exit status.

- bad input (the loaders' error types: file, line and key in the message): status 2;
- SIGINT (Ctrl-C): ``<prog>: interrupted (SIGINT)``, status 130; SIGTERM: status 143. The
  signal unwinds the program like an exception, so open output files are flushed and closed;
- any other error: ``<prog>: internal error: ...``, status 1;
- ``--debug`` anywhere on the command line lets the exception through (with its traceback).

``on_exit(status, error)`` (optional) runs on every exit path, e.g. to write ``summary.json``.
Depends on nothing above ``utils/`` so that ``eval/`` can use it too.
"""
import signal
import sys

DEBUG_FLAG = "--debug"
EXIT_INPUT, EXIT_INTERNAL, EXIT_SIGINT, EXIT_SIGTERM = 2, 1, 130, 143


class Terminated(BaseException):
    """Raised in the main thread by SIGTERM (a BaseException, like KeyboardInterrupt)."""


# The signal last received while a guarded tool runs. Python drops an exception raised in a
# finalizer ("Exception ignored in ... __del__"), so a signal that lands there would be lost:
# long loops call :func:`raise_if_signalled` to raise it again at a safe point.
_pending = None


def _on_sigterm(signum, frame):
    global _pending
    _pending = "SIGTERM"
    raise Terminated()


def _on_sigint(signum, frame):
    global _pending
    _pending = "SIGINT"
    raise KeyboardInterrupt()


def raise_if_signalled():
    """Raise again a SIGINT / SIGTERM received earlier in this guarded run (no-op otherwise)."""
    if _pending == "SIGINT":
        raise KeyboardInterrupt()
    if _pending == "SIGTERM":
        raise Terminated()


def one_line(exc):
    """The exception's message on one line."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text


def run_guarded(prog, body, argv=None, input_errors=(), on_exit=None):
    """``body(argv)`` -> exit status, with the exit rules of this module."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = DEBUG_FLAG in argv
    previous = {}
    try:  # Ctrl-C also works when the shell started us with SIGINT ignored (a background job)
        previous[signal.SIGTERM] = signal.signal(signal.SIGTERM, _on_sigterm)
        previous[signal.SIGINT] = signal.signal(signal.SIGINT, _on_sigint)
    except ValueError:  # not the main thread: leave the signals alone
        pass
    global _pending
    _pending = None
    status, error = 0, ""
    try:
        status = body(argv)
        status = 0 if status is None else int(status)
        raise_if_signalled()  # a signal swallowed on the way (e.g. inside a finalizer)
    except SystemExit as exc:  # argparse usage errors (status 2) and explicit exits
        code = exc.code
        status = code if isinstance(code, int) else (0 if code is None else EXIT_INPUT)
        if isinstance(code, str):
            print(f"{prog}: {code}", file=sys.stderr)
            error = code
    except KeyboardInterrupt:
        if debug:
            raise
        error = "interrupted (SIGINT)"
        print(f"{prog}: {error}; the output files written so far are complete up to the last "
              "row", file=sys.stderr)
        status = EXIT_SIGINT
    except Terminated:
        if debug:
            raise
        error = "terminated (SIGTERM)"
        print(f"{prog}: {error}; the output files written so far are complete up to the last "
              "row", file=sys.stderr)
        status = EXIT_SIGTERM
    except Exception as exc:  # noqa: BLE001 - every exit path gets one line
        if debug:
            raise
        if input_errors and isinstance(exc, input_errors):
            error = one_line(exc)
            status = EXIT_INPUT
            print(f"{prog}: {error}", file=sys.stderr)
        else:
            error = f"internal error: {type(exc).__name__}: {one_line(exc)}"
            status = EXIT_INTERNAL
            print(f"{prog}: {error} (run with {DEBUG_FLAG} for the traceback)", file=sys.stderr)
    finally:
        _pending = None  # only inside this guarded run
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if on_exit is not None:
        on_exit(status, error)
    return status


def guarded(prog, input_errors=()):
    """Decorator form of :func:`run_guarded` for ``main(argv=None) -> int`` functions."""
    def wrap(func):
        def main(argv=None):
            return run_guarded(prog, func, argv, input_errors)
        main.__name__, main.__doc__, main.__wrapped__ = func.__name__, func.__doc__, func
        return main
    return wrap
