"""Progress of a long loop (training steps, simulated steps, frames) on stderr.

On a terminal, one line rewritten in place; without one (a log file, a pipe, CI), plain lines: one
per tenth of the work and at least one a minute, so a log holds a few dozen readable lines and
never the thousands of carriage-return updates of a terminal bar.

The rate and the time left are measured from the end of the first update on: the first step of a
jitted loop includes its compilation, which would otherwise inflate the estimate (minutes shown for
a job of seconds), and a resumed loop counts only the steps of this call.
"""

from __future__ import annotations

import sys
import time
from typing import Callable, TextIO

TERMINAL_REFRESH_S = 0.2  # a terminal line is redrawn at most this often
LOG_EVERY_S = 60.0  # without a terminal, a line at least this often
LOG_FRACTIONS = 10  # ... and one per tenth of the total


def clock_text(seconds: float) -> str:
    """3725 -> '1:02:05', 65 -> '1:05'."""
    s = int(round(max(seconds, 0.0)))
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def count_text(n: float, scale: bool) -> str:
    if not scale or abs(n) < 1000:
        return f"{n:g}" if isinstance(n, float) else str(n)
    for factor, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(n) >= factor:
            return f"{n / factor:.3g}{suffix}"
    return str(n)


class Progress:
    """`total` units of work, `initial` of them done before this call (a resumed loop)."""

    def __init__(
        self,
        total: int,
        desc: str,
        unit: str = "it",
        *,
        initial: int = 0,
        enabled: bool = True,
        unit_scale: bool = False,
        stream: TextIO | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.total, self.desc, self.unit, self.unit_scale = int(total), desc, unit, unit_scale
        self.n = int(initial)
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.clock = clock
        isatty = getattr(self.stream, "isatty", None)
        self.terminal = bool(isatty and isatty())
        self.postfix = ""
        self._start = clock()
        self._ref: tuple[float, int] | None = None  # (time, n) after the first update: where the rate counts from
        self._last_draw = -float("inf")
        self._next_fraction = self._fraction_step(self.n) + 1
        self._width = 0
        self._drawn_n: int | None = None
        self._closed = False

    # -- the loop's calls
    def update(self, n: int = 1) -> None:
        self.n += int(n)
        now = self.clock()
        if self._ref is None:
            self._ref = (now, self.n)
        if not self.enabled:
            return
        if self.terminal:
            if now - self._last_draw >= TERMINAL_REFRESH_S or self.n >= self.total:
                self._draw(now)
        else:
            fraction = self._fraction_step(self.n)
            if fraction >= self._next_fraction or now - self._last_draw >= LOG_EVERY_S:
                self._next_fraction = fraction + 1
                self._draw(now)

    def skip(self, n: int) -> None:
        """n units found done (a resumed part of the work): counted, but not in the rate, which
        starts again after the next update (whose step may compile)."""
        self.n += int(n)
        self._ref = None

    def set_postfix(self, **items: object) -> None:
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_postfix_str(self, text: str) -> None:
        self.postfix = text

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if not self.enabled:
            return
        now = self.clock()
        if self.terminal:
            self._draw(now)
            self.stream.write("\n")
        elif self._drawn_n != self.n:
            self._draw(now, final=True)
        self.stream.flush()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what is shown
    def rate(self, now: float | None = None) -> float | None:
        """Units per second since the first update, or None before a second one."""
        if self._ref is None:
            return None
        now = self.clock() if now is None else now
        t_ref, n_ref = self._ref
        if self.n <= n_ref or now <= t_ref:
            return None
        return (self.n - n_ref) / (now - t_ref)

    def line(self, now: float | None = None, final: bool = False) -> str:
        now = self.clock() if now is None else now
        done = f"{count_text(self.n, self.unit_scale)}/{count_text(self.total, self.unit_scale)} {self.unit}"
        pct = f" ({100.0 * self.n / self.total:.0f}%)" if self.total > 0 else ""
        parts = [f"{self.desc}: {done}{pct}", f"{clock_text(now - self._start)} elapsed"]
        rate = self.rate(now)
        if rate is not None:
            parts.append(f"{count_text(rate, self.unit_scale) if rate >= 1000 else f'{rate:.3g}'} {self.unit}/s")
            if not final and self.n < self.total:
                parts.append(f"{clock_text((self.total - self.n) / rate)} left")
        text = ", ".join(parts)
        return f"{text} · {self.postfix}" if self.postfix else text

    def _fraction_step(self, n: int) -> int:
        return int(LOG_FRACTIONS * n / self.total) if self.total > 0 else 0

    def _draw(self, now: float, final: bool = False) -> None:
        self._last_draw, self._drawn_n = now, self.n
        text = self.line(now, final)
        if self.terminal:
            pad = max(self._width - len(text), 0)
            self._width = len(text)
            self.stream.write("\r" + text + " " * pad)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
