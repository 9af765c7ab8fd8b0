"""Progress bars on a terminal only (hil/progress.py)."""

from __future__ import annotations

import io

from hil.progress import progress


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_piped_output_gets_no_bar_and_the_items_unchanged() -> None:
    out = io.StringIO()
    assert list(progress(iter(range(5)), 5, "x", stream=out)) == [0, 1, 2, 3, 4]
    assert out.getvalue() == ""


def test_a_terminal_gets_a_bar_with_the_count() -> None:
    out = _Tty()
    assert list(progress(iter(range(5)), 5, "hil paper", stream=out)) == [0, 1, 2, 3, 4]
    text = out.getvalue()
    assert "hil paper" in text and "0/5" in text  # drawn at the start, cleared at the end
