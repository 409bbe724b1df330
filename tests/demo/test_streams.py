"""duss.streams: output whose reader went away (EPIPE here; a closed terminal gives EIO) is
dropped, never raised into the program that printed, and the demo prints through it."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterator
from typing import TextIO

import pytest

import duss.demo
from duss.streams import TolerantOutput, tolerant_stdio


@pytest.fixture
def gone() -> Iterator[TextIO]:
    """A line-buffered text stream on a pipe whose reader is already closed."""
    r, w = os.pipe()
    os.close(r)
    stream = os.fdopen(w, "w", buffering=1)
    yield stream
    stream.close()


def test_a_stream_whose_reader_is_gone_is_written_no_more_and_gets_devnull(
    gone: TextIO,
) -> None:
    out = TolerantOutput(gone)
    assert out.write("first line\n") == len("first line\n")
    assert isinstance(out.lost, BrokenPipeError)
    out.write("second line\n")
    out.flush()
    # /dev/null is on the pipe's descriptor now: the stream itself no longer fails either, so
    # neither does the interpreter's flush at exit.
    gone.write("written by someone else\n")
    gone.flush()


def test_tolerant_stdio_covers_print_and_puts_the_streams_back(gone: TextIO) -> None:
    saved = sys.stdout, sys.stderr
    sys.stdout = gone
    try:
        with tolerant_stdio():
            print("to a pipe nobody reads")
            print("and again")
            assert isinstance(sys.stdout, TolerantOutput) and sys.stdout.lost is not None
        assert sys.stdout is gone
    finally:
        sys.stdout, sys.stderr = saved
    assert sys.stderr is saved[1]


def test_the_demo_prints_through_it(gone: TextIO, monkeypatch: pytest.MonkeyPatch) -> None:
    """`duss demo | head`: the demo's prints after the reader left (the report's lines) must
    not end it; before, the first one raised BrokenPipeError out of the demo."""
    printed: list[str] = []

    def fly(args: argparse.Namespace) -> int:
        for line in ("duss demo: 3 vehicles", "duss demo: report run/report.md"):
            print(line)
            printed.append(line)
        return 0

    monkeypatch.setattr(duss.demo, "run", fly)
    monkeypatch.setattr(duss.demo, "unwind_on_termination", lambda: None)  # pytest's signals
    monkeypatch.setattr(sys, "stdout", gone)
    assert duss.demo.main(["--count", "3"]) == 0
    assert len(printed) == 2
