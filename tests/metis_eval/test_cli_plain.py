"""The list commands' plain-text tables."""

from __future__ import annotations

from metis_eval.cli.plain import columns


def test_columns_align_and_the_last_one_is_not_padded():
    text = columns(("name", "type", "help"), [("a", "int", "short"), ("longer", "str | none", "two\nlines")])
    assert text.splitlines() == [
        "name    type        help",
        "a       int         short",
        "longer  str | none  two lines",
    ]


def test_a_title_goes_above_and_cells_are_printed_as_they_are():
    text = columns(("id",), [("[bold]x[/]",), (3,)], title="suite (2 scenes)")
    assert text.splitlines() == ["suite (2 scenes)", "id", "[bold]x[/]", "3"]
