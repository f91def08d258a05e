"""The hostile-input probe as data: each probe is one bad or edge input and the behaviour promised for it.

A probe runs a callable and classifies what happened, with the verdicts of the reliability probe
(``shared/notes/reliability-probe.md``):

- ``ok``: it returned, and ``ok(result)`` holds (handled: skipped and reported, a per-sample
  status, a correct result);
- ``clear``: it raised ``ValueError``/``TypeError`` (``ConfigError`` and ``RecordingError`` are
  ``ValueError``\\ s) whose message names one of ``names``;
- ``bad``: any other exception, or an error that names none of ``names``;
- ``silent``: it returned, and ``ok`` is ``None`` (an error was due) or ``ok(result)`` fails;
- ``crash``: reserved for probes run in a child process that dies by a signal or times out.

``tests/reliability/test_probes.py`` asserts that every registered probe is ``ok`` or ``clear``;
``python -m tests.reliability`` prints the counts per area.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Probe", "Outcome", "verdict", "REGISTRY", "register", "run_cli"]


@dataclass(frozen=True)
class Probe:
    """One probe.

    Attributes:
        area: ``cli``, ``recordings``, ``vision``, ``geometry``, ``kinematics``, ``tracking``,
            ``pipeline``, ``checkpoints``, ``load``.
        name: what is tried, in a few words (unique within the area).
        fn: runs the probe; its return value goes to ``ok``.
        names: an error must name at least one of these (case-sensitive substrings of the message).
        ok: the check on a normal return; ``None`` when only an error is acceptable.
    """

    area: str
    name: str
    fn: Callable[[], Any]
    names: tuple[str, ...] = ()
    ok: Callable[[Any], bool] | None = None

    @property
    def id(self) -> str:
        return f"{self.area}: {self.name}"


@dataclass
class Outcome:
    verdict: str  # ok / clear / bad / silent / crash
    detail: str = ""
    result: Any = field(default=None, repr=False)


def verdict(probe: Probe) -> Outcome:
    """Run ``probe`` and classify the outcome (see the module docstring)."""
    try:
        result = probe.fn()
    except (ValueError, TypeError) as e:
        msg = f"{type(e).__name__}: {e}"
        if probe.names and any(n in str(e) for n in probe.names):
            return Outcome("clear", msg)
        return Outcome("bad", f"{msg} (names none of {probe.names})")
    except Exception as e:  # noqa: BLE001 - classifying every failure is the point
        return Outcome("bad", f"{type(e).__name__}: {e}")
    if probe.ok is None:
        return Outcome("silent", f"returned {result!r:.200} where an error naming {probe.names} was due", result)
    try:
        good = bool(probe.ok(result))
    except Exception as e:  # noqa: BLE001
        return Outcome("silent", f"the check on the result raised {type(e).__name__}: {e}", result)
    return Outcome("ok" if good else "silent", "" if good else f"result failed its check: {result!r:.200}", result)


#: Every probe module appends here at import (``tests/reliability/probes_*.py``).
REGISTRY: list[Probe] = []


def register(area: str, name: str, names: tuple[str, ...] | str = (), ok: Callable[[Any], bool] | None = None):
    """Decorator: register the decorated zero-argument function as a probe."""
    if isinstance(names, str):
        names = (names,)

    def deco(fn: Callable[[], Any]) -> Callable[[], Any]:
        REGISTRY.append(Probe(area, name, fn, tuple(names), ok))
        return fn

    return deco


@dataclass
class CliResult:
    rc: int
    out: str
    err: str

    @property
    def one_line_error(self) -> bool:
        """A user error as the CLI promises it: rc 2, ``dkpos <cmd>: <message>`` on stderr, no traceback."""
        lines = [ln for ln in self.err.strip().splitlines() if ln.strip()]
        return self.rc == 2 and len(lines) >= 1 and lines[-1].startswith("dkpos") and "Traceback" not in self.err


def run_cli(*argv: str) -> CliResult:
    """Run ``dkpos argv...`` in this process; an exception escaping ``main`` propagates (a traceback)."""
    from dkpos.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(list(argv))
        except SystemExit as e:  # argparse errors
            rc = e.code if isinstance(e.code, int) else 2
    return CliResult(int(rc), out.getvalue(), err.getvalue())
