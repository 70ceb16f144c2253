"""Progress of a long run, stage by stage, and its time limit (``codegen.max_seconds``).

The stages report through a callback about once a second with a dict of their counts (the enumerator:
regions, frontier, LPs; the point location: nodes, and regions placed out of the total where it knows
them). :class:`Progress` hands each stage its callback: it prints a line (when asked), with an estimate
of the time left where the counts give one, passes the dict on to a caller's own callback, and ends the
run with :class:`TimeLimitError` (a :class:`~empc.errors.BudgetError`) once it is past its limit.
"""

from __future__ import annotations

import sys
import time

from empc.errors import BudgetError

#: Seconds between two printed lines of a stage.
_EVERY = 1.0


class TimeLimitError(BudgetError):
    """The run went past its time limit; ``key`` names the setting."""

    def __init__(self, message, key):
        super().__init__(message)
        self.key = key


class Progress:
    """The progress callbacks of one run.

    Parameters
    ----------
    echo : bool or callable, optional
        True: a line on stderr per report; a callable: called with each stage's dict (its ``"stage"``
        key added); None or False: silent.
    max_seconds : float, optional
        The run's time limit, from its start; None for none.
    key : str
        The setting that sets the limit, for the error message.
    """

    def __init__(self, echo=None, max_seconds=None, key="codegen.max_seconds"):
        self.echo, self.max_seconds, self.key = echo, max_seconds, key
        self.started = time.perf_counter()
        self.current = None

    def stage(self, name: str):
        """The callback of stage ``name``: ``report(info)`` with the stage's counts (``elapsed``, the
        stage's time, is added when missing). When echoing, at most a line a second, the first a second
        into the stage naming it, so that a quick run prints nothing."""
        self.current = name
        self.check()
        started = time.perf_counter()
        printed = [started]
        announced = []

        def report(info):
            self.check()
            now = time.perf_counter()
            info = info if "elapsed" in info else {**info, "elapsed": now - started}
            if callable(self.echo):
                self.echo({**info, "stage": name})
            elif self.echo and now - printed[0] >= _EVERY:
                printed[0] = now
                if not announced:
                    print(f"empc: {name} ...", file=sys.stderr, flush=True)
                    announced.append(name)
                print(f"  {name}: {describe(info)}", file=sys.stderr, flush=True)

        return report

    def check(self):
        """BudgetError once the run is past its limit."""
        if self.max_seconds is None:
            return
        elapsed = time.perf_counter() - self.started
        if elapsed > self.max_seconds:
            raise TimeLimitError(f"stopped after {elapsed:.1f} s in the {self.current or 'run'}: more than {self.key} = "
                              f"{self.max_seconds:g} s", self.key)


def describe(info: dict) -> str:
    """One line of a stage's counts, with the time left where ``done`` and ``total`` give it."""
    parts = []
    for key, value in info.items():
        if key in ("elapsed", "done", "total", "stage"):
            continue
        parts.append(f"{value:,} {key}" if isinstance(value, int) else f"{key} {value}")
    if "done" in info and "total" in info and info["total"]:
        done, total = info["done"], info["total"]
        parts.append(f"{done:,} of {total:,}")
        if 0 < done < total:
            left = info["elapsed"] * (total - done) / done
            parts.append(f"about {left:.0f} s left")
    parts.append(f"{info.get('elapsed', 0.0):.1f} s")
    return ", ".join(parts)
