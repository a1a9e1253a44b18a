"""Command line: ``highfi <command> ...``. Units people use at this edge (mm, km/h, mm/s).

Each stage module that offers a command exposes ``add_parser(subparsers)`` which registers
its sub-command and sets ``func`` (a callable taking the parsed ``argparse.Namespace`` and
returning an exit code). Bad input (``InputError``/``ValueError`` from the library) exits
with status 2 and a one-line message, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading

from highfi.errors import InputError

# Modules that register sub-commands; a module missing from this tree is skipped.
COMMAND_MODULES = ("highfi.cli_loads", "highfi.cli_run", "highfi.cli_ground")


class Parser(argparse.ArgumentParser):
    """argparse with its own errors as status 2 and no traceback (shared by the CLIs)."""

    def error(self, message: str) -> None:
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, a batch scheduler, a container stop), raised like Ctrl-C so that
    a long job unwinds the same way: finished work is kept and worker processes are
    stopped instead of being left running without a parent."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated


def run_command(prog: str, args: argparse.Namespace) -> int:
    """Call ``args.func(args)``; bad input (InputError, or a file that cannot be opened)
    gives status 2 and a one-line message, Ctrl-C status 130 and SIGTERM 143 (both after
    the command has unwound), a closed output pipe (``| head``) status 0. Anything else is
    a bug and keeps its traceback: a plain ValueError from deep inside numpy is not the
    user's fault and must not look like it."""
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_terminated) if main_thread else None
    try:
        return int(args.func(args) or 0)
    except (InputError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(f"{prog} {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"{prog} {args.command}: terminated (SIGTERM)", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print(f"{prog} {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        sys.stderr.close()  # the reader went away: nothing left to report to
        return 0
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="highfi", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    return run_command("highfi", build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
