"""Plain-text and Markdown renderings shared by the CLI and the docs."""

from __future__ import annotations

import math

from morphsim.errors import InputError
from morphsim.util import atomic_write

__all__ = ["markdown_table", "table", "update_marked_block"]


def _fmt(value) -> str:
    if isinstance(value, bool) or value is None:
        return "" if value is None else ("yes" if value else "no")
    if isinstance(value, float):
        if math.isnan(value):
            return ""
        return f"{value:.4g}"
    return str(value)


def markdown_table(rows: list[dict]) -> str:
    """The calibration comparison rows as a Markdown table."""
    head = (
        "| quantity | source | published | model | error | relative | in band | fitted | note |\n"
        "|---|---|---:|---:|---:|---:|---|---|---|"
    )
    lines = [head]
    for r in rows:
        rel = r["relative_error"]
        rel_text = "" if math.isnan(rel) else f"{100 * rel:+.2f} %"
        lines.append(
            f"| {r['key']} | {r['source']} | {_fmt(r['published'])} | {r['model']:.5g} | "
            f"{r['error']:+.3g} | {rel_text} | {_fmt(r['within_tolerance'])} | "
            f"{_fmt(r['fitted'])} | {r['note']} |"
        )
    return "\n".join(lines)


def update_marked_block(path, name: str, body: str) -> None:
    """Replace the text between ``<!-- name:begin -->`` and ``<!-- name:end -->`` in a file."""
    import re
    from pathlib import Path

    path = Path(path)
    text = path.read_text()
    pattern = re.compile(rf"(<!-- {name}:begin -->\n).*?(\n<!-- {name}:end -->)", re.S)
    if not pattern.search(text):
        raise InputError(f"{path} has no <!-- {name}:begin --> ... <!-- {name}:end --> block")
    atomic_write(path, pattern.sub(lambda m: m.group(1) + body + m.group(2), text))


def table(headers: list[str], rows: list[list[str]]) -> str:
    """A generic Markdown table of already formatted cells (a ``|`` in a cell is escaped)."""

    def cells(values) -> str:
        return "| " + " | ".join(str(c).replace("|", "\\|") for c in values) + " |"

    lines = [cells(headers), "|" + "---|" * len(headers)]
    lines += [cells(row) for row in rows]
    return "\n".join(lines)
