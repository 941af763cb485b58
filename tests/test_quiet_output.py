"""PyBullet's stray C-level lines ('pybullet build time', 'argv[0]=') never reach the terminal or a log."""

from __future__ import annotations

import subprocess
import sys

SCRIPT = """
import sys
print("before", flush=True)
from cloth_gym.sim import ClothSim
sim = ClothSim()
sim.step([0.0, 0.01, 0.0])
second = ClothSim()
second.close()
sim.close()
print("after", flush=True)
print("to stderr", file=sys.stderr, flush=True)
"""


def test_import_and_connect_print_nothing_but_our_own_lines():
    result = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout == "before\nafter\n"  # order kept, nothing lost, no 'argv[0]='
    assert result.stderr == "to stderr\n"  # no 'pybullet build time: ...'


def test_quiet_block_keeps_python_output_written_before_it(capfd):
    from cloth_gym.sim.quiet import quiet_native_output

    print("kept", end="")
    with quiet_native_output():
        import os

        os.write(1, b"dropped")
    print("also kept")
    out, _ = capfd.readouterr()
    assert out == "keptalso kept\n"
