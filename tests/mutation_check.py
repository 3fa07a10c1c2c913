"""Does the default suite bite? Break one core function at a time and run the tests that
should notice.

Each mutation replaces one exact piece of source text (it must occur once), runs the named
test files with ``pytest -x``, and restores the file whatever happens. A mutation is caught when
the tests fail. Run from the project root (not collected by pytest)::

    python tests/mutation_check.py            # all mutations
    python tests/mutation_check.py lqr cop    # some of them, by name

Compiled kernels recompile after a mutation of their module and again after its restore, so a
full run takes a while (about a minute per kernel mutation on two cores).
"""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]
    what: str


MUTATIONS = (
    Mutation("level-step", "hidyn/hqp/kernels.py",
             "du = qT[:rank].T @ s\n",
             "du = 0.9 * (qT[:rank].T @ s)\n",
             ("tests/test_hqp_cascade.py",),
             "the cascade's least-squares level step shortened by 10 %"),
    Mutation("contact-rows", "hidyn/tasks/kernels.py",
             "b[6 * k + r] = drift[f, r] + D[r] * vel[f, r]",
             "b[6 * k + r] = D[r] * vel[f, r]",
             ("tests/test_tasks.py", "tests/test_stack_assembly.py"),
             "the contact constraint (Eq. 2) without its drift term J'v"),
    Mutation("eq14-torques", "hidyn/tasks/kernels.py",
             "acc -= J[f, r, j] * y[c0 + r]",
             "acc += J[f, r, j] * y[c0 + r]",
             ("tests/test_controller.py",),
             "Eq. 14's torques with the contact wrenches' sign flipped"),
    Mutation("cop-rows", "hidyn/tasks/contacts.py",
             "X = length / 2 - self._margin",
             "X = length - self._margin",
             ("tests/test_tasks.py",),
             "the CoP constraint's fore-aft half length doubled"),
    Mutation("lqr-gains", "hidyn/controller/balance.py",
             "self._K = tuple(lqr_axis_gains(mass, z, float(h), design) for h in half)",
             "self._K = tuple(0.5 * lqr_axis_gains(mass, z, float(h), design) for h in half)",
             ("tests/test_balance.py",),
             "the designed LQR's gains halved"),
    Mutation("estimator-update", "hidyn/sim/kernels.py",
             "        v[i] = v_pred + kv * residual\n\n\n@nb.njit(cache=True, nogil=True)\n"
             "def observer_update_gated",
             "        v[i] = v_pred\n\n\n@nb.njit(cache=True, nogil=True)\n"
             "def observer_update_gated",
             ("tests/test_sim_estimation.py",),
             "the joint observer's velocity correction dropped"),
    Mutation("fall-detection", "hidyn/experiments/metrics.py",
             "if height[n - 1] < 0.7 * height[0]:",
             "if height[n - 1] < 0.3 * height[0]:",
             ("tests/test_metrics.py",),
             "a fall read only below 30 % of the pelvis height instead of 70 %"),
    Mutation("rest-judgement", "hidyn/experiments/rest.py",
             "if t - max(self.rest_since, self.after) >= self.criteria.hold - 1e-9:",
             "if t - max(self.rest_since, self.after) >= 0.5 * self.criteria.hold - 1e-9:",
             ("tests/test_studies.py", "tests/test_balance_scenario.py"),
             "the rest judged after half the hold time"),
    Mutation("fault-spike", "hidyn/sim/faults.py",
             "w[:3] += s.force",
             "w[:3] += 0.0 * s.force",
             ("tests/test_faults.py",),
             "the F/T spike's force not injected"),
    Mutation("watchdog", "hidyn/sim/sim_server.py",
             "fresh = now - self._last_command_ns <= self.config.watchdog_ms * 1e6",
             "fresh = True",
             ("tests/test_realtime.py",),
             "the sim-server's watchdog never trips"),
)


def run(mutation: Mutation) -> tuple[bool, str, float]:
    """Apply, test, restore; returns (caught, the first failing test or the summary, seconds)."""
    path = ROOT / mutation.path
    source = path.read_text()
    count = source.count(mutation.old)
    if count != 1:
        raise SystemExit(f"{mutation.name}: the text to replace occurs {count} times in "
                         f"{mutation.path}; update the mutation")
    start = time.perf_counter()
    try:
        path.write_text(source.replace(mutation.old, mutation.new))
        command = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                   *mutation.tests]
        proc = subprocess.run(command, check=False, cwd=ROOT, capture_output=True, text=True)
    finally:
        path.write_text(source)
    lines = proc.stdout.splitlines()
    failed = [line for line in lines if line.startswith("FAILED")]
    summary = failed[0] if failed else (lines[-1] if lines else proc.stderr[-200:])
    return proc.returncode != 0, summary, time.perf_counter() - start


def main(names: list[str]) -> int:
    chosen = [m for m in MUTATIONS if not names or m.name in names]
    missed = 0
    for m in chosen:
        caught, summary, seconds = run(m)
        missed += not caught
        print(f"{'caught' if caught else 'MISSED'}  {m.name:18s} {m.what}  ({seconds:.0f} s)\n"
              f"        {summary}", flush=True)
    print(f"{len(chosen) - missed} of {len(chosen)} mutations caught")
    return 1 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
