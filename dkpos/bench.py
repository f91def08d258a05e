"""``dkpos bench``: run the side-by-side benchmarks of ``benchmarks/``.

The scripts live in the repository (they import the peer libraries of the
``dev`` extra), so this command looks for them beside the package.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path


def benchmarks_dir() -> Path:
    return Path(__file__).resolve().parent.parent / "benchmarks"


def available() -> list[str]:
    d = benchmarks_dir()
    return sorted(p.stem.removeprefix("bench_") for p in d.glob("bench_*.py")) if d.is_dir() else []


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("names", nargs="*", help="benchmarks to run (default: all); e.g. vision kinematics")
    parser.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    parser.add_argument("--quick", action="store_true", help="pass --quick to each script (smaller sizes)")


def main(args: argparse.Namespace) -> int:
    names = available()
    if not names:
        print(f"dkpos bench: no benchmarks found in {benchmarks_dir()} (run from a source checkout)", file=sys.stderr)
        return 2
    if args.list:
        print("\n".join(names))
        return 0
    chosen = args.names or names
    unknown = sorted(set(chosen) - set(names))
    if unknown:
        print(f"dkpos bench: unknown benchmark(s) {unknown}; available: {names}", file=sys.stderr)
        return 2
    status = 0
    for name in chosen:
        script = benchmarks_dir() / f"bench_{name}.py"
        print(f"== {name} ==", flush=True)
        cmd = [sys.executable, str(script)] + (["--quick"] if args.quick else [])
        status |= subprocess.call(cmd)
    return status
