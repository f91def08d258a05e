"""The ``dkpos`` command.

Each subcommand lives beside the stage it drives, in a module exposing
``add_arguments(parser)`` and ``main(args) -> int``; this file only maps names
to modules and imports the one that runs, so ``dkpos --help`` stays instant and
never loads torch, open3d or matplotlib.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("dkpos.pipeline.commands_run", "run the paper's positioning experiment and write its report"),
    "evaluate": ("dkpos.pipeline.commands_evaluate", "evaluate the pipeline on many random scenes or recordings"),
    "render": ("dkpos.sim.commands", "render a simulated Kinect sequence to disk"),
    "train-classifier": ("dkpos.recognition.commands", "train the 7-20-3-3 BP shape classifier"),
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
    module = _load(name)
    if module is None:
        print(f"dkpos {name}: not available in this build ({COMMANDS[name][0]} is missing)", file=sys.stderr)
        return 2
    sub = argparse.ArgumentParser(prog=f"dkpos {name}", description=COMMANDS[name][1])
    module.add_arguments(sub)
    args = sub.parse_args(rest)
    return int(module.main(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
