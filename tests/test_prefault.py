"""The two-process loop's start: copy-on-write pages broken after the fork, the estimator's
period constants computed before the first tick."""

import os
import sys

import numpy as np
import pytest

from hidyn.experiments.prefault import _shared_runs, break_copy_on_write
from hidyn.sim.estimation import EstimatorConfig, LegImuEstimator

linux_fork = pytest.mark.skipif(not (sys.platform.startswith("linux") and hasattr(os, "fork")),
                                reason="needs Linux and os.fork")


@linux_fork
def test_break_copy_on_write_leaves_no_shared_page_after_a_fork():
    block = np.ones(4 << 20 // 8)  # 4 MB written before the fork: shared after it
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            page = os.sysconf("SC_PAGE_SIZE")
            before = sum(n for _, n in _shared_runs(page))
            copied, seconds, reason = break_copy_on_write()
            after = sum(n for _, n in _shared_runs(page))
            os.write(write_fd, f"{before} {copied} {after} {seconds} {reason!r}".encode())
            code = 0
        finally:
            os._exit(code)
    os.close(write_fd)
    message = os.read(read_fd, 4096).decode()
    os.close(read_fd)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, message
    before, copied, after, seconds, reason = message.split(" ", 4)
    if "failed" in reason:  # a kernel before 5.14: nothing to check but the report
        pytest.skip(f"MADV_POPULATE_WRITE unsupported here: {reason}")
    assert int(before) >= block.nbytes  # the block at least was shared
    assert int(copied) >= block.nbytes
    assert int(after) < 64 * 4096, "pages still shared after the prefault"
    assert reason == "''"
    assert float(seconds) < 5.0


def test_estimator_prepare_computes_the_observer_gains_of_the_period():
    from hidyn.model import load_robot

    robot = load_robot("sarcos-lower-body")
    estimator = LegImuEstimator(robot.model, [c.frame for c in robot.contacts],
                                config=EstimatorConfig(joint_velocity="observer"))
    observer = estimator.joint_observer
    assert observer is not None and np.isnan(observer._gain[0])
    estimator.prepare(1e-3)
    assert observer._gain[0] == 1e-3
    assert observer.gains(1e-3 + 1e-15) == observer._gain[1:]  # the same period: no recursion
