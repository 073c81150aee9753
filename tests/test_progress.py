"""bench/progress.py: plain lines without a terminal, one redrawn line on one, and a rate and time
left that leave out the first (compiling) step."""

import io
import re

from bench.progress import LOG_EVERY_S, Progress, clock_text, count_text


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_without_a_terminal_it_writes_a_few_plain_lines_not_carriage_returns():
    out, clock = io.StringIO(), Clock()
    bar = Progress(1000, "train", "steps", stream=out, clock=clock)
    for _ in range(1000):
        clock.t += 0.01
        bar.update(1)
    bar.close()
    text = out.getvalue()
    lines = text.splitlines()
    assert "\r" not in text
    assert 10 <= len(lines) <= 11, lines  # one per tenth (the last is the closing line)
    assert all(line.startswith("train: ") for line in lines)
    assert lines[-1].startswith("train: 1000/1000 steps (100%)")


def test_without_a_terminal_a_slow_loop_still_writes_a_line_a_minute():
    out, clock = io.StringIO(), Clock()
    bar = Progress(10_000, "generate", "steps", stream=out, clock=clock)
    for _ in range(5):
        clock.t += LOG_EVERY_S + 1
        bar.update(1)  # 5 of 10,000: no tenth crossed
    assert len(out.getvalue().splitlines()) == 5


def test_the_rate_and_time_left_leave_out_the_first_step_which_compiles():
    out, clock = io.StringIO(), Clock()
    bar = Progress(100, "train", "steps", stream=out, clock=clock)
    clock.t = 100.0  # the first step compiles: 100 s
    bar.update(1)
    for _ in range(9):  # then 1 step a second
        clock.t += 1.0
        bar.update(1)
    assert bar.rate() == 1.0
    line = bar.line()
    assert "1:30 left" in line, line  # 90 steps at 1 step/s (counting the compilation: 16:21)
    assert "1:49 elapsed" in line  # the elapsed time does count the compilation


def test_a_resumed_loop_counts_only_the_steps_of_this_call_in_its_rate():
    out, clock = io.StringIO(), Clock()
    bar = Progress(1000, "train", "steps", initial=500, stream=out, clock=clock)
    clock.t = 30.0
    bar.update(1)
    assert bar.rate() is None  # one step in: nothing to measure yet
    clock.t += 2.0
    bar.update(4)
    assert bar.rate() == 2.0
    bar.skip(400)  # found done: counted, not measured
    assert bar.n == 905 and bar.rate() is None


def test_on_a_terminal_one_line_is_redrawn_and_closed_with_a_newline():
    out, clock = Terminal(), Clock()
    bar = Progress(50, "frames", "frames", stream=out, clock=clock)
    for _ in range(50):
        clock.t += 1.0
        bar.update(1)
    bar.set_postfix(loss="0.1")
    bar.close()
    text = out.getvalue()
    assert text.count("\n") == 1 and text.endswith("\n")
    assert text.count("\r") >= 50
    assert re.search(r"frames: 50/50 frames \(100%\).*· loss=0\.1 *\n$", text)


def test_disabled_it_writes_nothing():
    out, clock = io.StringIO(), Clock()
    bar = Progress(10, "train", stream=out, clock=clock, enabled=False)
    for _ in range(10):
        clock.t += 100.0
        bar.update(1)
    bar.close()
    assert out.getvalue() == ""


def test_clock_and_count_texts():
    assert (clock_text(65), clock_text(3725), clock_text(0.4)) == ("1:05", "1:02:05", "0:00")
    assert (count_text(999, True), count_text(12_345, True), count_text(12_345, False)) == ("999", "12.3k", "12345")
