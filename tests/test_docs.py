"""The README and docs/ hold no hand-typed results: every generated block equals the file a script
wrote, the quickstart block equals what the quickstart writes on its seed, links resolve, nothing
points outside the repository, and the README stays a front door (<= 200 lines)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from agents.studies import docs_blocks
from tests.test_scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
QUICKSTART_COMMANDS = (
    'pip install torch==2.13.0 && pip install -e . && python scripts/quickstart.py',
    'pip install torch==2.13.0 && pip install -e ".[dev]" && python -m pytest',
)


update_docs = load_script("update_docs")


# ----------------------------------------------------------------------------- the pages of this checkout
def test_every_generated_block_equals_its_source():
    stale = docs_blocks.stale_blocks(ROOT)
    assert not stale, "stale generated blocks (run python scripts/update_docs.py): " + ", ".join(
        block.label for block in stale)


def test_readme_is_a_front_door_with_the_two_commands_verbatim():
    text = README.read_text(encoding="utf-8")
    assert len(text.split("\n")) <= 200 + 1  # 200 lines and the final newline
    blocks = re.findall(r"```bash\n(.*?)```", text, re.S)
    for command in QUICKSTART_COMMANDS:
        assert command + "\n" in blocks, command
    names = [b.source for b in docs_blocks.find_blocks(README)]
    assert "docs/quickstart_output.md" in names


def _pages() -> list[Path]:
    return docs_blocks.pages(ROOT)


@pytest.mark.parametrize("page", _pages(), ids=lambda p: p.name)
def test_relative_links_resolve(page: Path):
    text = page.read_text(encoding="utf-8")
    missing = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+://|#|mailto:", target):
            continue
        if not (page.parent / target.split("#")[0]).exists():
            missing.append(target)
    assert missing == []


def test_nothing_refers_outside_the_repository():
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    checked = [ROOT / p for p in tracked if p.endswith(".md")] + [ROOT / "scripts" / "collect_data.py"]
    offenders = [str(p.relative_to(ROOT)) for p in checked if p.exists()
                 and any(ref in p.read_text(encoding="utf-8") for ref in ("../shared", "shared/calibration.md"))]
    assert offenders == []


# ----------------------------------------------------------------------------- the quickstart block
def _table_cells(line: str) -> list[str]:
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


def _without_wall_columns(lines: list[str]) -> list[str]:
    """Mask the cells of table columns whose header names a wall time (not reproducible)."""
    out, wall = [], set()
    for line in lines:
        if not line.startswith("|"):
            wall = set()
            out.append(line)
            continue
        cells = _table_cells(line)
        if not wall and any("wall" in c for c in cells) and not set("".join(cells)) <= set("-: "):
            wall = {i for i, c in enumerate(cells) if "wall" in c}
        out.append("|".join("*" if i in wall and not set(c) <= set("-: ") else c for i, c in enumerate(cells)))
    return out


def test_readme_quickstart_block_is_what_the_quickstart_writes_on_its_seed(tmp_path):
    """Rerun the quickstart's CGPDM part (--agent-steps 0, seed 0) and compare its summary.md with the
    committed docs/quickstart_output.md (the README's block): the rerun's lines must be the file's first
    lines; the agent table after them is checked by the slow test below."""
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "quickstart.py"), "--agent-steps", "0",
                             "--out-dir", str(tmp_path), "--workers", "2"],
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    fresh = (tmp_path / "summary.md").read_text(encoding="utf-8").strip("\n").split("\n")
    committed = (ROOT / "docs" / "quickstart_output.md").read_text(encoding="utf-8").strip("\n").split("\n")
    assert fresh == committed[:len(fresh)], "docs/quickstart_output.md is stale: run python scripts/quickstart.py --docs"


@pytest.mark.slow
def test_the_whole_quickstart_output_matches_the_committed_block(tmp_path):
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "quickstart.py"), "--out-dir", str(tmp_path)],
                            capture_output=True, text=True, timeout=3600)
    assert result.returncode == 0, result.stderr[-3000:]
    fresh = (tmp_path / "summary.md").read_text(encoding="utf-8").strip("\n").split("\n")
    committed = (ROOT / "docs" / "quickstart_output.md").read_text(encoding="utf-8").strip("\n").split("\n")
    assert _without_wall_columns(fresh) == _without_wall_columns(committed)


# ----------------------------------------------------------------------------- update_docs and docs_blocks
def _repo(tmp_path: Path, page: str, files: dict[str, str]) -> Path:
    (tmp_path / "docs").mkdir()
    (tmp_path / "README.md").write_text(page, encoding="utf-8")
    for name, text in files.items():
        (tmp_path / name).write_text(text, encoding="utf-8")
    return tmp_path


def test_update_docs_fills_md_sections_and_csv_tables_and_check_reports_stale(tmp_path, capsys):
    page = ("intro\n<!-- generated: docs/t.md#Second; by: python make.py -->\nold\n<!-- end generated -->\n"
            "mid\n<!-- generated: docs/t.csv -->\n<!-- end generated -->\nend\n")
    root = _repo(tmp_path, page, {"docs/t.md": "## First\n1\n## Second\nkept\n### sub\nalso\n## Third\nno\n",
                                  "docs/t.csv": "name,value (m)\na|b,0.5\n"})
    assert update_docs.main(["--check", "--root", str(root)]) == 1
    assert "stale: README.md:2 <- docs/t.md#Second" in capsys.readouterr().out
    assert update_docs.main(["--root", str(root)]) == 0
    text = (root / "README.md").read_text(encoding="utf-8")
    assert text == ("intro\n<!-- generated: docs/t.md#Second; by: python make.py -->\nkept\n### sub\nalso\n\n"
                    "<sub>Written by `python make.py` into `docs/t.md`.</sub>\n<!-- end generated -->\nmid\n"
                    "<!-- generated: docs/t.csv -->\n| name | value (m) |\n|---|---|\n| a\\|b | 0.5 |\n\n"
                    "<!-- end generated -->\nend\n")
    assert update_docs.main(["--check", "--root", str(root)]) == 0
    (root / "docs" / "t.csv").write_text("name,value (m)\na,0.6\n", encoding="utf-8")
    assert [b.source for b in docs_blocks.stale_blocks(root)] == ["docs/t.csv"]


def test_update_docs_commands_lists_each_command_once_with_every_block_it_fills(tmp_path, capsys):
    page = ("<!-- generated: docs/a.md; by: python a.py -->\n<!-- end generated -->\n"
            "<!-- generated: docs/b.md -->\n<!-- end generated -->\n"
            "<!-- generated: docs/a.md#S; by: python a.py -->\n<!-- end generated -->\n")
    root = _repo(tmp_path, page, {"docs/a.md": "## S\n1\n", "docs/b.md": "2\n"})
    assert update_docs.main(["--commands", "--root", str(root)]) == 0
    assert capsys.readouterr().out == ("python a.py\n    fills: README.md:1 <- docs/a.md; README.md:5 <- docs/a.md#S\n")
    assert (root / "README.md").read_text(encoding="utf-8") == page  # listing rewrites nothing


@pytest.mark.parametrize("page, message", [
    ("<!-- generated: docs/a.md -->\nx\n", "not closed"),
    ("x\n<!-- end generated -->\n", "without a start marker"),
    ("<!-- generated: docs/a.md -->\n<!-- generated: docs/a.md -->\n<!-- end generated -->\n", "starts inside"),
    ("<!-- generated: ../outside.md -->\n<!-- end generated -->\n", "inside the repository"),
    ("<!-- generated: docs/a.txt -->\n<!-- end generated -->\n", r"\.md or \.csv"),
    ("<!-- generated docs/a.md -->\n", "malformed marker"),
])
def test_update_docs_refuses_broken_markers(tmp_path, page, message):
    root = _repo(tmp_path, page, {"docs/a.md": "a\n"})
    with pytest.raises(ValueError, match=message):
        docs_blocks.stale_blocks(root)


def test_update_docs_names_a_missing_source_or_heading(tmp_path):
    root = _repo(tmp_path, "<!-- generated: docs/none.md -->\n<!-- end generated -->\n", {})
    with pytest.raises(FileNotFoundError, match="docs/none.md does not exist"):
        docs_blocks.stale_blocks(root)
    root2 = tmp_path / "second"
    root2.mkdir()
    _repo(root2, "<!-- generated: docs/a.md#Missing -->\n<!-- end generated -->\n", {"docs/a.md": "## Other\n"})
    with pytest.raises(ValueError, match="no heading 'Missing'"):
        docs_blocks.stale_blocks(root2)


def test_wall_columns_are_masked_only_in_their_table():
    lines = ["| a | wall (s) |", "|---|---|", "| x | 12 |", "", "| b | c |", "|---|---|", "| 1 | 2 |"]
    assert _without_wall_columns(lines)[2] == "x|*" and _without_wall_columns(lines)[6] == "1|2"
