"""Progress of long work: a live bar on a terminal, one plain line per stage elsewhere.

A log file, a CI job or a notebook cell gets no escape codes and no line per tick: each
stage prints one line when it ends, with its final figure (``solve on 1000 knots:
converged after 17 iterations, cost 0.03897``). On a terminal the bar updates in place,
is cleared when the stage ends, and leaves that same line behind, so a solve that
converges early never leaves a bar standing at "3/300".
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

from tqdm import tqdm


def is_terminal(stream: TextIO) -> bool:
    """True for a stream that is an interactive terminal (where a bar can redraw)."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty()) if isatty is not None else False
    except (ValueError, OSError):  # a closed or detached stream
        return False


class Progress:
    """The progress of one stage of `total` steps.

    Args:
        total: the number of steps the stage may take (a solve's iteration cap).
        title: what the stage is, the start of its closing line.
        enabled: False prints nothing at all.
        unit: the name of one step, in the closing line and the bar.
        stream: where to write (stderr by default).
        initial: steps already done (a resumed sweep).
    """

    def __init__(self, total: int, *, title: str, enabled: bool = True, unit: str = "it",
                 stream: TextIO | None = None, initial: int = 0):
        self.title = title
        self.total = int(total)
        self.count = int(initial)
        self.unit = unit
        self.enabled = bool(enabled)
        self._stream = sys.stderr if stream is None else stream
        self._postfix = ""
        self._start = time.perf_counter()
        self._closed = False
        live = self.enabled and is_terminal(self._stream)
        self._bar = tqdm(total=self.total, initial=self.count, desc=title, leave=False, unit=unit,
                         file=self._stream, disable=not live, dynamic_ncols=True)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, steps: int = 1) -> None:
        self.count += steps
        self._bar.update(steps)

    def set_description(self, text: str) -> None:
        """What the bar shows now (the closing line keeps the title)."""
        self._bar.set_description(text, refresh=False)

    def set_postfix(self, **values) -> None:
        """Figures the bar shows after its count; the closing line repeats the last ones."""
        self._postfix = ", ".join(f"{name} {value}" for name, value in values.items())
        self._bar.set_postfix(values, refresh=True)

    def write(self, text: str) -> None:
        """A line above the bar (or just a line), e.g. a warning during the stage."""
        if self.enabled:
            self._bar.write(text, file=self._stream)

    def close(self, summary: str | None = None) -> None:
        """Ends the stage: clears the bar and writes ``title: summary`` (by default the
        count, the time taken and the last figures)."""
        if self._closed:
            return
        self._closed = True
        self._bar.close()
        if not self.enabled:
            return
        if summary is None:
            seconds = time.perf_counter() - self._start
            summary = f"{self.count}/{self.total} {self.unit} in {seconds:.1f} s"
            if self._postfix:
                summary += f" ({self._postfix})"
        print(f"{self.title}: {summary}", file=self._stream, flush=True)
