"""The task table's error column: what a person reads, and no resend of the table for digits nobody reads."""

from __future__ import annotations

import math

from app.ui.task_panel import ERROR_FLOOR, UNMEASURED, error_cell


def test_an_error_that_changes_only_past_two_digits_reads_the_same() -> None:
    """Errors that differ only past two significant digits, or that are all below the floor (nothing a person sees:
    the solver's rounding at a reached target, a pointing error of 1e-5 rad), give the same cell: with the arm at
    rest the table's text does not change, so it is not resent to every page ten times a second."""
    assert error_cell(1.92e-12) == error_cell(3e-05) == error_cell(-1.4e-05) == f"< {ERROR_FLOOR:.0e}"
    assert error_cell(4.026e-03) == error_cell(4.031e-03) == "0.004"
    assert error_cell(0.01234) == error_cell(0.01236) == "0.012"


def test_an_error_a_person_would_tell_apart_reads_differently() -> None:
    """Errors a person would tell apart (two significant digits differ, or a sign) give different cells, and a task
    without an error reads as a dash, never "nan"."""
    cells = {error_cell(e) for e in (0.012, 0.015, -0.012, 1.5e-4, 2.5e-3, 0.0, 1.0)}
    assert len(cells) == 7
    assert error_cell(math.nan) == UNMEASURED
