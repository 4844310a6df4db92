"""The tutorial's differentiable-rollout examples (sections 4a-4c) run as written."""

import re
import subprocess
import sys
from pathlib import Path

TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"


def test_the_differentiable_rollout_examples_run(tmp_path):
    blocks = re.findall(r"```python\n(.*?)```", TUTORIAL.read_text(), re.S)
    setup = "import numpy as np, diffcodesign as dcd, solvers\n" \
            "obj = dcd.Objective(dcd.layout('b'), target=(-0.15, 0.10), condition='codesign')\n"
    chosen = [b for b in blocks if any(k in b for k in ("simulate(L, tau)", "rollout(x, obj)", "record_closed_loop"))]
    assert len(chosen) == 3
    script = tmp_path / "tutorial_examples.py"  # Warp compiles kernels from source files, not exec()
    script.write_text(setup + "\n".join(chosen) + "\nassert float(loss.numpy()[0]) >= 0 and grad.shape == (1, obj.dim)\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600,
                          cwd=TUTORIAL.parents[1])
    assert done.returncode == 0, done.stderr[-3000:]
