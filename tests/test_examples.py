"""Every script in examples/ runs, as a user would run it, and prints what it promises.

The scripts are found by glob, so a new example is run too: with the arguments in
:data:`ARGS` (none by default: it must then be quick as it is) and checked by its entry in
:data:`CHECKS` (by default: exit code 0 and some output). Each runs in a subprocess with a
timeout, with short durations; the kernels are compiled (and cached) apart first when the
cache is cold, so that no subprocess spends its timeout compiling.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))

#: the short runs' arguments
ARGS = {
    "custom_stack.py": ["--duration", "0.3"],
    # the shortest run that is judged: the push ends at 1.1 s, survival is 2 s at rest after
    # it (measured at rest from 1.77 s with the default options)
    "push_experiment.py": ["--duration", "4"],
    "driver_loop.py": ["--duration", "1.5"],
}

#: per example [s]: generous, for a machine shared with other test runs
TIMEOUT_S = 300.0


def _number(pattern: str, out: str) -> float:
    match = re.search(pattern, out)
    assert match, f"{pattern!r} not in the output:\n{out}"
    return float(match.group(1))


def check_custom_stack(out: str) -> None:
    assert "control modes: {'ok': 300}" in out
    # most of the way to the target 20 mm away (measured: 2.4 mm left at 0.3 s)
    assert _number(r"CoM error ([0-9.]+) mm", out) < 10.0


def check_push_experiment(out: str) -> None:
    assert re.search(r"^survived: True ", out, re.MULTILINE)
    assert 0.0 < _number(r"max CoM deviation: ([0-9.]+) mm", out) < 100.0


def check_cascade_alone(out: str) -> None:
    # the top level holds exactly; the task gets the best the limits allow (0.9 - 0.6); the
    # regulariser shares what is left without moving y0
    assert _number(r"level 1 limits\s+max slack (\S+)  v", out) <= 1e-12
    assert abs(_number(r"level 2 task\s+max slack (\S+)  v", out) - 0.3) <= 1e-9
    assert "y = [0.6 0.2 0.2]" in out
    # without priorities the limits are broken
    flat = out.split("without priorities")[1]
    assert _number(r"level 1 limits\s+max slack (\S+)", flat) > 0.05


def check_own_robot_from_urdf(out: str) -> None:
    assert "my-g1-legs: 12 joints" in out and "mode: ok" in out
    assert len(re.findall(r"^  \w+_joint\s+[+-]\d+\.\d{3}$", out, re.MULTILINE)) == 12
    force = _number(r"vertical contact force ([0-9.]+) N", out)
    weight = _number(r"weight ([0-9.]+) N", out)
    assert abs(force - weight) <= 0.01 * weight  # standing still: the soles carry the weight


def check_driver_loop(out: str) -> None:
    from hidyn.sim.shm import segment_name

    assert _number(r"answered (\d+) samples", out) > 0
    assert _number(r"driver: (\d+) commands", out) > 0
    assert "sim-server stopped" in out  # stopped by its signal, not killed
    endpoint = re.search(r"driver at (shm://\S+)", out).group(1)
    assert not (Path("/dev/shm") / segment_name(endpoint)).exists()  # the segment is gone


CHECKS = {
    "custom_stack.py": check_custom_stack,
    "push_experiment.py": check_push_experiment,
    "cascade_alone.py": check_cascade_alone,
    "own_robot_from_urdf.py": check_own_robot_from_urdf,
    "driver_loop.py": check_driver_loop,
}


@pytest.fixture(scope="module", autouse=True)
def warm_kernels():
    """Compile the kernels apart when their cache is cold (minutes; seconds otherwise)."""
    from hidyn.experiments.kernel_cache import compile_apart, uncached_kernels
    from hidyn.experiments.scenarios import ScenarioOptions

    if uncached_kernels() != []:
        for conditions in ("real", "ideal"):
            compile_apart("push", ScenarioOptions(conditions=conditions))


def test_examples_are_found():
    names = {p.name for p in EXAMPLES}
    assert set(CHECKS) <= names, names
    assert set(ARGS) <= names, names


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_runs(path: Path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    try:
        done = subprocess.run([sys.executable, str(path), *ARGS.get(path.name, [])],
                              check=False, cwd=ROOT, env=env, capture_output=True, text=True,
                              timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"{path.name} did not finish within {TIMEOUT_S:g} s:\n{e.stdout}\n{e.stderr}")
    out = done.stdout
    assert done.returncode == 0, f"exit {done.returncode}\n{out}\n{done.stderr[-4000:]}"
    assert out.strip(), f"{path.name} printed nothing"
    check = CHECKS.get(path.name)
    if check is not None:
        try:
            check(out)
        except AssertionError as e:
            raise AssertionError(f"{path.name}: {e}\n--- output:\n{out}") from e
