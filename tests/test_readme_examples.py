"""The README's examples run as written, at tiny sizes: each Python block is extracted, its size line
swapped for a tiny one (the swap must match, so an edited example fails here until this test follows),
and run in a fresh interpreter; every `python scripts/...` command line parses with the script's own
argument parser."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from tests.test_scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
PYTHON_BLOCKS = re.findall(r"```python\n(.*?)```", README, re.S)
BASH_LINES = [line.split("#")[0].strip() for block in re.findall(r"```bash\n(.*?)```", README, re.S)
              for line in block.splitlines() if line.strip().startswith("python scripts/")]

# (a phrase that identifies the example, {text as written: the tiny version})
TINY = [
    ("SAC(", {"total_timesteps=100_000": "total_timesteps=64"}),
    ("collect_datasets", {"n_train, max_iter = 10, 200": "n_train, max_iter = 2, 3"}),
    ("run_recipe", {"episodes, iterations, goals = 8, 400, 20": "episodes, iterations, goals = 1, 2, 1"}),
]


def test_every_python_example_has_a_tiny_version():
    assert len(PYTHON_BLOCKS) == len(TINY)
    for block in PYTHON_BLOCKS:
        assert sum(key in block for key, _ in TINY) == 1, block[:200]


@pytest.mark.parametrize("key, swaps", TINY, ids=[key.strip("(") for key, _ in TINY])
def test_python_example_runs_at_tiny_size(tmp_path, key, swaps):
    (block,) = [b for b in PYTHON_BLOCKS if key in b]
    for written, tiny in swaps.items():
        assert written in block, f"the README example changed: {written!r} not found"
        block = block.replace(written, tiny)
    result = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, capture_output=True, text=True,
                            timeout=900, env={"OMP_NUM_THREADS": "1", **_env()})
    assert result.returncode == 0, result.stderr[-4000:]
    assert "argv[0]=" not in result.stdout and "pybullet build time" not in result.stderr


def _env() -> dict[str, str]:
    import os

    return {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}


@pytest.mark.parametrize("line", BASH_LINES)
def test_readme_command_lines_parse(line, capsys):
    words = shlex.split(line)
    script = ROOT / words[1]
    assert script.is_file(), words[1]
    module = load_script(script.stem)
    if hasattr(module, "parse_args"):
        try:
            module.parse_args(words[2:])  # SystemExit (argparse error) fails the test ...
        except SystemExit:
            error = capsys.readouterr().err
            # ... unless it only says that a file the command reads (an earlier command's output) is not there yet
            assert "error: argument" in error and "no file at 'outputs/" in error, error
