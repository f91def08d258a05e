"""The ``dkpos`` command.

Each subcommand lives beside the stage it drives, in a module exposing
``add_arguments(parser)`` and ``main(args) -> int``; this file only maps names
to modules and imports the one that runs, so ``dkpos --help`` stays instant and
never loads torch, open3d or matplotlib.

A user error that escapes a command (:func:`is_user_error`: a bad setting, recording or checkpoint) is
printed as one line, ``dkpos <cmd>: <message>``, on stderr and the exit status is 2; any other exception
is a defect and keeps its traceback.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import os
import signal
import sys
from collections.abc import Sequence

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("dkpos.pipeline.commands_run", "run the paper's positioning experiment and write its report"),
    "evaluate": ("dkpos.pipeline.commands_evaluate", "evaluate the pipeline on many random scenes or recordings"),
    "render": ("dkpos.sim.commands", "render a simulated Kinect sequence to disk"),
    "sim-realism": ("dkpos.sim.commands_realism", "measure the simulator's Kinect artefacts beside real captures"),
    "train-classifier": ("dkpos.pipeline.commands_classifier", "train the 7-20-3-3 BP shape classifier"),
    "train-end-to-end": ("dkpos.pipeline.commands_train", "train the whole chain end to end"),
    "bench": ("dkpos.bench", "run the benchmarks in benchmarks/ (ours vs the peer libraries)"),
}


def build_parser() -> argparse.ArgumentParser:
    from dkpos import __version__

    parser = argparse.ArgumentParser(
        prog="dkpos",
        description="Differentiable Kinect perception and kinematics for autonomous manipulator positioning.",
    )
    parser.add_argument("--version", action="version", version=f"dkpos {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def _load(name: str):
    module_name = COMMANDS[name][0]
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as e:
        if e.name == module_name:
            return None
        raise


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0] not in COMMANDS:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
        return 0
    name, rest = argv[0], argv[1:]
    from dkpos.outputs import acknowledge_stop, stop_on_signals, stop_requested

    # SIGTERM and SIGHUP stop a command the way Ctrl-C does: its temporary outputs are removed, and it
    # ends with one line and status 130 instead of a traceback.
    with stop_on_signals():
        try:
            return _run(name, rest)
        except KeyboardInterrupt as e:
            acknowledge_stop()
            print(f"dkpos {name}: interrupted{f' ({e})' if str(e) else ''}", file=sys.stderr)
            return 130
        except SystemExit as e:
            acknowledge_stop()
            # Lightning ends an interrupted fit or predict with exit(1) from inside its KeyboardInterrupt handler
            if isinstance(e.__context__, KeyboardInterrupt):
                print(f"dkpos {name}: interrupted", file=sys.stderr)
                return 130
            raise
        except Exception:
            acknowledge_stop()
            # a stop request raised inside a C extension's callback can come out as that library's error
            if stop_requested():
                print(f"dkpos {name}: interrupted", file=sys.stderr)
                return 130
            raise


def _run(name: str, rest: list[str]) -> int:
    module = _load(name)
    if module is None:
        print(f"dkpos {name}: not available in this build ({COMMANDS[name][0]} is missing)", file=sys.stderr)
        return 2
    sub = argparse.ArgumentParser(prog=f"dkpos {name}", description=COMMANDS[name][1])
    module.add_arguments(sub)
    args = sub.parse_args(rest)
    try:
        return int(module.main(args) or 0)
    except Exception as e:
        if not is_user_error(e):
            raise
        print(f"dkpos {name}: {one_line(e)}", file=sys.stderr)
        return 2


def is_user_error(e: BaseException) -> bool:
    """Whether ``e`` is bad input the user can fix (a setting, a file), reported without a traceback.

    These are the subclasses of :class:`dkpos.errors.UserError` (``ConfigError``, ``CheckpointError``,
    ``RecordingError``, ``OutputError``); anything else is a defect of dkpos and keeps its traceback.
    """
    from dkpos.errors import UserError

    return isinstance(e, UserError)


def one_line(e: BaseException) -> str:
    """The error's message on one line (a user error is reported as ``dkpos <cmd>: <message>``)."""
    return " ".join(str(e).split()) or type(e).__name__


def entry() -> None:
    """The ``dkpos`` console script: :func:`main`, ending at once after a stop request.

    An interrupted command has removed its temporary outputs by the time :func:`main` returns 130, so
    the process ends at once; otherwise the interpreter's teardown runs without its final
    garbage-collection pass over torch's and Lightning's objects, which alone takes 1-2 s.
    """
    rc = main()
    # The work is done and its outputs are in place: a late stop request changes nothing, and the
    # teardown is kept short by sparing it a full collection over torch's and Lightning's objects.
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_IGN)
    gc.freeze()
    if rc == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    raise SystemExit(rc)


if __name__ == "__main__":
    entry()
