"""Generated blocks of README.md and docs/*.md: each is filled from a file a script wrote.

Every number in the README and the docs comes from a file a script wrote; these functions copy
those files into the pages, so a page never holds a number typed by hand. A block:

    <!-- generated: docs/compare_agents.md; by: python scripts/compare_agents.py --stage table -->
    (filled in by refresh_pages)
    <!-- end generated -->

* ``<path>``: the source, relative to the repository root: a ``.md`` file (copied as is) or a
  ``.csv`` file (rendered as a markdown table). ``<path>#<heading>`` takes only the section
  under that markdown heading (up to the next heading of the same or a higher level).
* ``; by: <command>`` (optional): the command that wrote the source; shown under the block.

    stale = stale_blocks(root)   # the blocks whose content differs from their source
    refresh_pages(root)          # rewrite every page with a stale block (atomically); the blocks it refreshed

``root`` is always the repository root (the folder holding README.md and docs/). The command line
is ``scripts/update_docs.py``; ``tests/test_docs.py`` keeps this checkout's pages fresh.
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass
from pathlib import Path

from cloth_gym.utils import atomic_open

START = re.compile(r"^<!-- generated: (?P<spec>.+?) -->$")
END = "<!-- end generated -->"
HEADING = re.compile(r"^(?P<level>#{1,6})\s+(?P<text>.+?)\s*#*\s*$")


@dataclass(frozen=True)
class Block:
    """One generated block of a page: lines ``start`` (the start marker) to ``end`` (the end marker), 0-based."""

    page: Path
    start: int
    end: int
    source: str  # repository-relative path
    section: str | None
    command: str | None

    @property
    def label(self) -> str:
        return f"{self.page.name}:{self.start + 1} <- {self.source}" + (f"#{self.section}" if self.section else "")


def pages(root: Path) -> list[Path]:
    """README.md and every docs/*.md that exists."""
    return [p for p in [root / "README.md", *sorted((root / "docs").glob("*.md"))] if p.is_file()]


def parse_spec(spec: str, where: str) -> tuple[str, str | None, str | None]:
    """``path[#section][; by: command]`` -> (path, section, command)."""
    command: str | None = None
    if "; by:" in spec:
        spec, command = (part.strip() for part in spec.split("; by:", 1))
        if not command:
            raise ValueError(f"{where}: empty command after 'by:'")
    path_text, _, section_text = spec.partition("#")
    path, section = path_text.strip(), section_text.strip() or None
    if not path or Path(path).is_absolute() or ".." in Path(path).parts:
        raise ValueError(f"{where}: the source must be a path inside the repository, got {path!r}")
    if Path(path).suffix not in (".md", ".csv"):
        raise ValueError(f"{where}: the source must be a .md or .csv file, got {path!r}")
    return path, section, command


def find_blocks(page: Path, text: str | None = None) -> list[Block]:
    """The generated blocks of ``page``; ValueError for an unclosed, nested or stray marker."""
    lines = (page.read_text(encoding="utf-8") if text is None else text).split("\n")
    blocks: list[Block] = []
    open_at: int | None = None
    spec: tuple[str, str | None, str | None] = ("", None, None)  # of the open block
    for number, line in enumerate(lines):
        match = START.match(line.strip())
        where = f"{page.name}:{number + 1}"
        if match:
            if open_at is not None:
                raise ValueError(f"{where}: a generated block starts inside the one opened at line {open_at + 1}")
            open_at, spec = number, parse_spec(match["spec"], where)
        elif line.strip() == END:
            if open_at is None:
                raise ValueError(f"{where}: '{END}' without a start marker")
            blocks.append(Block(page, open_at, number, *spec))
            open_at = None
        elif line.strip().startswith("<!-- generated"):
            raise ValueError(f"{where}: malformed marker {line.strip()!r} (expected '<!-- generated: PATH -->')")
    if open_at is not None:
        raise ValueError(f"{page.name}:{open_at + 1}: generated block not closed with '{END}'")
    return blocks


def section_of(text: str, heading: str, where: str) -> str:
    """The lines under the markdown heading ``heading`` (exact text) up to the next heading of its level or higher."""
    lines = text.split("\n")
    for index, line in enumerate(lines):
        match = HEADING.match(line)
        if match and match["text"] == heading:
            level = len(match["level"])
            end = next((j for j in range(index + 1, len(lines))
                        if (m := HEADING.match(lines[j])) and len(m["level"]) <= level), len(lines))
            return "\n".join(lines[index + 1:end])
    raise ValueError(f"{where}: no heading {heading!r} in the source")


def csv_table(text: str) -> str:
    """A CSV file as a markdown table (cells as written; '|' escaped)."""
    rows = [row for row in csv.reader(io.StringIO(text)) if row]
    if not rows:
        raise ValueError("empty CSV")
    cell = [[value.replace("|", "\\|") for value in row] for row in rows]
    lines = ["| " + " | ".join(cell[0]) + " |", "|" + "---|" * len(cell[0])]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in cell[1:]])


def render(block: Block, root: Path) -> list[str]:
    """The lines that belong between the markers of ``block``."""
    source = root / block.source
    if not source.is_file():
        raise FileNotFoundError(f"{block.label}: source {block.source} does not exist (run the script that writes it)")
    if source.resolve() == block.page.resolve():
        raise ValueError(f"{block.label}: a page cannot include itself")
    text = source.read_text(encoding="utf-8")
    if block.section:
        text = section_of(text, block.section, block.label)
    body = csv_table(text) if source.suffix == ".csv" else text
    lines = body.strip("\n").split("\n") + [""]  # the blank line ends a table before the end marker
    if block.command:
        lines.append(f"<sub>Written by `{block.command}` into `{block.source}`.</sub>")
    return lines


def updated_text(page: Path, root: Path) -> tuple[str, list[Block]]:
    """(the page with every block refreshed, the blocks that changed)."""
    text = page.read_text(encoding="utf-8")
    lines = text.split("\n")
    changed = []
    for block in reversed(find_blocks(page, text)):
        new = render(block, root)
        if lines[block.start + 1:block.end] != new:
            changed.append(block)
            lines[block.start + 1:block.end] = new
    return "\n".join(lines), changed[::-1]


def stale_blocks(root: Path) -> list[Block]:
    """Every block (of every page) whose content differs from its source."""
    return [block for page in pages(root) for block in updated_text(page, root)[1]]


def block_commands(root: Path) -> dict[str, list[str]]:
    """Each distinct ``by:`` command of every page, in page order -> the blocks it fills (labels)."""
    commands: dict[str, list[str]] = {}
    for page in pages(root):
        for block in find_blocks(page):
            if block.command:
                commands.setdefault(block.command, []).append(block.label)
    return commands


def refresh_pages(root: Path) -> list[Block]:
    """Rewrite each page under ``root`` that holds a stale block with every block refreshed (atomically, per
    page); the blocks that were stale, in page order (:func:`stale_blocks` only lists them)."""
    stale: list[Block] = []
    for page in pages(root):
        text, changed = updated_text(page, root)
        if changed:
            with atomic_open(page, "w") as handle:
                handle.write(text)
        stale += changed
    return stale
