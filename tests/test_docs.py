"""The documentation site builds without a warning, and its runnable example runs.

``mkdocs build --strict`` fails on any warning: a docstring mkdocstrings cannot parse (e.g. a
grouped ``P, D:`` entry under ``Args:``), a broken link or anchor, a page missing from the nav,
a snippet whose file is gone, or a CLI reference hook that cannot build the parsers.
"""

from __future__ import annotations

import os
import re
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_docs_build_strict(tmp_path):
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (pip install -e '.[docs]')")
    pytest.importorskip("mkdocstrings", reason="mkdocstrings is not installed (pip install -e '.[docs]')")
    pytest.importorskip("material", reason="mkdocs-material is not installed (pip install -e '.[docs]')")
    site = tmp_path / "site"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]), "NO_MKDOCS_2_WARNING": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"),
         "-d", str(site)],
        check=False, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    log = result.stdout + result.stderr
    assert result.returncode == 0, log[-4000:]
    assert "WARNING" not in log, log[-4000:]
    # the generated parts are there: the CLI reference from the parsers, the API from the code
    cli = (site / "cli" / "index.html").read_text()
    for text in ("hidyn run", "--impulse", "hidyn sim-server", "--watchdog-ms", "hidyn bench hqp"):
        assert text in cli, text
    api = (site / "api" / "hqp" / "index.html").read_text()
    assert "HierarchicalSolver" in api and "solve_hierarchy" in api
    assert ":class:<code>" not in api  # Sphinx roles rendered as code (docs/_hooks)
    stacks = (site / "stacks" / "index.html").read_text()
    assert "gains scaled to it from the paper" in stacks  # examples/custom_stack.py, as it is


def test_custom_stack_example_runs(capsys):
    module = runpy.run_path(str(ROOT / "examples" / "custom_stack.py"), run_name="example")
    assert module["main"](["--duration", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "custom: CoM shift with posture and force regularisation" in out
    assert re.search(r"^3\s+10\s+0\s+force_regularizer \(ForceRegularizer\)$", out, re.MULTILINE), out
    assert "control modes: {'ok': 300}" in out, out
    # the CoM went most of the way to the target 20 mm away (measured: 2.4 mm left at 0.3 s)
    error_mm = float(re.search(r"CoM error ([0-9.]+) mm", out).group(1))
    assert error_mm < 10.0, out


def test_readme_stack_example_runs(capsys):
    """The README's ``Stack.add`` example, as it is in the README, builds and steps."""
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## A stack of one's own", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.DOTALL).group(1)
    assert "stack.add(" in code
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102 - the README's own code
    out = capsys.readouterr().out
    assert "custom: CoM shift with posture and force regularisation" in out
    assert re.search(r"^3\s+10\s+0\s+force_regularizer \(ForceRegularizer\)$", out, re.MULTILINE), out
    assert str(namespace["out"].mode.value) == "ok", out
    tau = namespace["out"].tau
    assert tau.shape == (namespace["robot"].model.nv - 6,) and np.all(np.isfinite(tau)), tau
