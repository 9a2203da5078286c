"""Plain-text tables of evaluation results that fit a terminal's width (100 columns by default)."""

from __future__ import annotations

from collections.abc import Sequence

from logloc.evaluation.metrics import ALL

DEFAULT_WIDTH = 100


def _line(cells: Sequence[str], widths: Sequence[int], n_left: int) -> str:
    parts = [c.ljust(w) if i < n_left else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths, strict=True))]
    return "  ".join(parts).rstrip()


def render(header: Sequence[str], body: Sequence[Sequence[str]], n_groups: int, *,
           width: int = DEFAULT_WIDTH, rows_per_entry: int = 1) -> str:
    """Columns aligned (group columns left, the others right), a rule under the header and
    one above the overall (``all``) entry.

    When the table would be wider than ``width`` (long condition or log names), each
    entry's group values go on a line of their own above its numbers, so no value is cut.
    """
    widths = [max([len(h), *(len(r[i]) for r in body)]) for i, h in enumerate(header)]
    if sum(widths) + 2 * (len(widths) - 1) <= width or not n_groups:
        return _render(header, body, widths, n_groups, n_groups, rows_per_entry)
    # the numbers alone, indented under a line that names the entry
    num_widths = widths[n_groups:]
    lines = ["  ".join(header[:n_groups])]
    numbers = _render(header[n_groups:], [r[n_groups:] for r in body], num_widths, 0, 0, 1).splitlines()
    head, rule, rows = numbers[0], numbers[1], numbers[2:]
    lines += ["  " + head, "  " + rule]
    for i, cells in enumerate(body):
        if i % rows_per_entry == 0:
            if n_groups and all(c == ALL for c in cells[:n_groups]) and i:
                lines.append("  " + rule)
            lines.append("  ".join(c for c in cells[:n_groups]))
        lines.append("  " + rows[i])
    return "\n".join(line.rstrip() for line in lines)


def _render(header: Sequence[str], body: Sequence[Sequence[str]], widths: Sequence[int], n_left: int,
            n_groups: int, rows_per_entry: int) -> str:
    rule = "  ".join("-" * w for w in widths)
    lines = [_line(header, widths, n_left), rule]
    for i, cells in enumerate(body):
        if i % rows_per_entry == 0 and n_groups and all(c == ALL for c in cells[:n_groups]) and i:
            lines.append(rule)
        lines.append(_line(cells, widths, n_left))
    return "\n".join(lines)
