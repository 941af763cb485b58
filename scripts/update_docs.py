"""Fill the generated blocks of README.md and docs/*.md from the files scripts wrote.

Every number in the README and the docs comes from a file a script wrote; this script
copies those files into the pages, so a page never holds a number typed by hand. A block:

    <!-- generated: docs/compare_agents.md; by: python scripts/compare_agents.py --stage table -->
    (filled in by this script)
    <!-- end generated -->

* ``<path>``: the source, relative to the repository root: a ``.md`` file (copied as is) or a
  ``.csv`` file (rendered as a markdown table). ``<path>#<heading>`` takes only the section
  under that markdown heading (up to the next heading of the same or a higher level).
* ``; by: <command>`` (optional): the command that wrote the source; shown under the block.

    python scripts/update_docs.py            # rewrite every stale block (atomic per file)
    python scripts/update_docs.py --check    # list stale blocks, exit 1 if any (tests/test_docs.py)
    python scripts/update_docs.py --commands # every command behind a block, once, with what it fills

The blocks are read and filled by :mod:`agents.studies.docs_blocks`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agents.studies.docs_blocks import block_commands, refresh_pages, stale_blocks

REPO_ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only list stale blocks; exit 1 if any")
    parser.add_argument("--root", type=Path, default=REPO_ROOT, help="repository root (default: this checkout)")
    parser.add_argument("--commands", action="store_true",
                        help="print each command that writes a block's source, once, with the blocks it fills")
    args = parser.parse_args(argv)
    if args.commands:
        for command, labels in block_commands(args.root).items():
            print(f"{command}\n    fills: {'; '.join(labels)}")
        return 0
    stale = stale_blocks(args.root) if args.check else refresh_pages(args.root)
    for block in stale:
        print(("stale: " if args.check else "updated: ") + block.label)
    if not stale:
        print("all generated blocks are up to date")
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
