"""Console tables: a report's :class:`~pkmpipe.formatting.TextTable` as a rich table, and any
rich table laid out to the console's width.

Rich alone shrinks the widest columns first and then cuts every column evenly, so a table of
many columns shows ``t…`` headers, or empty cells at 80 characters. :func:`fit` instead keeps
every word whole: it word-wraps the cells where the columns' longest words fit side by side,
and otherwise transposes the table (one row per column, one column per row) and splits it into
blocks of as many columns as fit.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass

from rich.console import Console, RenderableType
from rich.markup import escape
from rich.measure import Measurement
from rich.table import Table
from rich.text import Text

from pkmpipe.formatting import TextTable

__all__ = ["fit", "rich_table"]

#: Wide enough to measure any cell on one line.
_UNBOUNDED = 10_000


def rich_table(
    title: str,
    t: TextTable,
    left: Collection[str] = (),
    cell: Callable[[str, str], str] | None = None,
    dim_rows: Collection[int] = (),
) -> Table:
    """``t`` as a rich table titled ``title``: the columns ``left`` left-aligned, the rest
    right-aligned; ``cell(column title, text)`` the markup of a cell (default: the text as it
    is, escaped), the rows at the indices ``dim_rows`` dimmed."""
    table = Table(title=title)
    header = t.console_header
    for col in header:
        table.add_column(escape(col), justify="left" if col in left else "right")
    for i, row in enumerate(t.rows):
        cells = [
            escape(c) if cell is None else cell(col, c) for col, c in zip(header, row, strict=True)
        ]
        table.add_row(*cells, style="dim" if i in dim_rows else None)
    return table


@dataclass(frozen=True)
class _Span:
    """The width a column needs (characters, without padding): ``least`` for its longest
    word, the rest wrapped; ``most`` for its widest cell on one line."""

    least: int
    most: int


def _span(console: Console, cells: Sequence[RenderableType]) -> _Span:
    options = console.options.update_width(_UNBOUNDED)
    sizes = [Measurement.get(console, options, c) for c in cells]
    return _Span(
        max((s.minimum for s in sizes), default=0), max((s.maximum for s in sizes), default=0)
    )


def _column_spans(console: Console, table: Table) -> list[_Span]:
    """Each column's :class:`_Span`: of its header and cells, within its own bounds."""
    spans = []
    for c in table.columns:
        s = _span(console, [*([c.header] if table.show_header else []), *c.cells])
        if c.width is not None:
            s = _Span(c.width, c.width)
        elif c.min_width is not None:
            s = _Span(max(s.least, c.min_width), max(s.most, c.min_width))
        spans.append(s)
    return spans


def _overhead(table: Table, n_columns: int) -> int:
    """The characters of ``table``'s borders and padding with ``n_columns`` columns."""
    _, right, _, left = table.padding
    padding = n_columns * (left + right) - (0 if table.pad_edge else left + right)
    if table.box is None:
        return padding
    return padding + (n_columns - 1) + (2 if table.show_edge else 0)


def _widths(spans: Sequence[_Span], room: int) -> list[int] | None:
    """Column widths within ``room`` characters that keep every word whole (the widest
    columns narrowed first, none below its longest word); ``None`` if there are none."""
    if sum(s.least for s in spans) > room:
        return None

    def total(cap: int) -> int:
        return sum(max(s.least, min(s.most, cap)) for s in spans)

    lo, hi = 0, max((s.most for s in spans), default=0)
    while lo < hi:  # the largest cap that fits: total() grows with the cap
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if total(mid) <= room else (lo, mid - 1)
    widths = [max(s.least, min(s.most, lo)) for s in spans]
    spare = room - sum(widths)
    for i, s in enumerate(spans):  # what the cap leaves, one character each, left first
        if spare and widths[i] < s.most:
            widths[i] += 1
            spare -= 1
    return widths


def _laid_out(console: Console, table: Table) -> Table | None:
    """``table`` itself if it fits the console's width on one line per row, with its columns'
    widths set if it fits only wrapped; ``None`` if a word would have to be cut."""
    spans = _column_spans(console, table)
    room = console.width - _overhead(table, len(spans))
    if sum(s.most for s in spans) <= room:
        return table
    widths = _widths(spans, room)
    if widths is None:
        return None
    for column, width in zip(table.columns, widths, strict=True):
        column.width = width
    return table


def fit(console: Console, table: Table, keys: int = 1) -> list[Table]:
    """``table`` laid out to ``console``'s width without cutting a word: as it is if it fits;
    word-wrapped (its columns' widths set) if it fits so; otherwise transposed: one row per
    column after the first ``keys``, one column per row (titled by its ``keys`` cells), in
    blocks of as many columns as fit, each block titled ``title (i/n)``. A table without a
    header, or that fits in no layout, is returned as it is (rich cuts it)."""
    laid = _laid_out(console, table)
    if laid is not None:
        return [laid]
    if not table.show_header or not 0 < keys < len(table.columns) or not table.row_count:
        return [table]
    return _transposed(console, table, keys) or [table]


def _plain(cell: RenderableType) -> str:
    if isinstance(cell, Text):
        return cell.plain
    return Text.from_markup(cell).plain if isinstance(cell, str) else str(cell)


def _transposed(console: Console, table: Table, keys: int) -> list[Table] | None:
    """:func:`fit`'s transposed layout; ``None`` if one column beside the labels does not
    fit."""
    columns = table.columns
    cells = [list(c.cells) for c in columns]
    label = Text(" ".join(h for h in (_plain(c.header) for c in columns[:keys]) if h))
    labels = [c.header for c in columns[keys:]]
    heads = [
        Text(" ".join(_plain(cells[k][i]) for k in range(keys))) for i in range(table.row_count)
    ]
    values = [[cells[j][i] for j in range(keys, len(columns))] for i in range(table.row_count)]
    label_span = _span(console, [label, *labels])
    spans = [_span(console, [h, *v]) for h, v in zip(heads, values, strict=True)]
    blocks = None
    # the labels on one line each where a column fits beside them, else wrapped
    for label_width in dict.fromkeys((label_span.most, label_span.least)):

        def fits(block: Sequence[int], label_width: int = label_width) -> bool:
            room = console.width - _overhead(table, 1 + len(block))
            return label_width + sum(spans[i].least for i in block) <= room

        blocks = _blocks(len(spans), fits)
        if blocks is not None:
            break
    if blocks is None:
        return None
    out = []
    for b, block in enumerate(blocks):
        t = Table(
            title=_numbered(table.title, b, len(blocks)),
            caption=table.caption if b == len(blocks) - 1 else None,
            box=table.box,
            show_edge=table.show_edge,
            padding=table.padding,
            pad_edge=table.pad_edge,
            show_lines=table.show_lines,
        )
        t.add_column(label, justify="left", min_width=label_width)
        for i in block:
            t.add_column(heads[i], justify="right", style=table.rows[i].style)
        for j, name in enumerate(labels):
            t.add_row(name, *(values[i][j] for i in block), style=columns[keys + j].style)
        out.append(_laid_out(console, t) or t)
    return out


def _blocks(n: int, fits: Callable[[Sequence[int]], bool]) -> list[list[int]] | None:
    """``range(n)`` in consecutive blocks that each ``fits``: as few as fit in order, then as
    even as they can be; ``None`` if one alone does not fit."""
    greedy: list[list[int]] = [[]]
    for i in range(n):
        if fits([*greedy[-1], i]):
            greedy[-1].append(i)
        elif greedy[-1] and fits([i]):
            greedy.append([i])
        else:
            return None
    per, extra = divmod(n, len(greedy))
    ends = list(itertools.accumulate(per + (b < extra) for b in range(len(greedy))))
    even = [list(range(end - per - (b < extra), end)) for b, end in enumerate(ends)]
    return even if all(fits(b) for b in even) else greedy


def _numbered(title: str | Text | None, b: int, n: int) -> str | Text | None:
    if n == 1 or title is None:
        return title
    return title + f" ({b + 1}/{n})"
