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


def _in_forked_child(work) -> str:
    """Fork; the child runs ``work()`` and sends back the string it returns."""
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.write(write_fd, work().encode())
            code = 0
        finally:
            os._exit(code)
    os.close(write_fd)
    message = os.read(read_fd, 4096).decode()
    os.close(read_fd)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, message
    return message


@linux_fork
def test_break_copy_on_write_leaves_no_shared_page_after_a_fork():
    block = np.ones((4 << 20) // 8)  # 4 MB written before the fork: shared after it

    def child() -> str:
        page = os.sysconf("SC_PAGE_SIZE")
        before = sum(n for _, n in _shared_runs(page))
        copied, seconds, reason = break_copy_on_write()
        after = sum(n for _, n in _shared_runs(page))
        return f"{before} {copied} {after} {seconds} {reason!r}"

    before, copied, after, seconds, reason = _in_forked_child(child).split(" ", 4)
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


def _inner_pages(block: np.ndarray) -> slice:
    """The entries of :func:`_frames` for the pages that lie wholly inside ``block``."""
    page = os.sysconf("SC_PAGE_SIZE")
    lo, hi = block.ctypes.data, block.ctypes.data + block.nbytes
    return slice(-(-lo // page) - lo // page, hi // page - lo // page)


def _frames(block: np.ndarray) -> np.ndarray:
    """Page frame numbers of the block's pages (zeros without CAP_SYS_ADMIN)."""
    page = os.sysconf("SC_PAGE_SIZE")
    start = block.ctypes.data // page
    count = -(-(block.ctypes.data + block.nbytes) // page) - start
    with open("/proc/self/pagemap", "rb") as pagemap:
        pagemap.seek(start * 8)
        entries = np.frombuffer(pagemap.read(count * 8), dtype=np.uint64)
    return entries & np.uint64((1 << 55) - 1)


@linux_fork
def test_after_the_partner_copied_the_pages_stay_where_they_are():
    # the two-process loop's order: the child copies the shared pages, then the parent makes
    # its pages (exclusive now) writable again without copying them
    block = np.arange(float((4 << 20) // 8))  # 4 MB, pages of its own
    frames = _frames(block)
    page = os.sysconf("SC_PAGE_SIZE")

    def child() -> str:
        copied, _, reason = break_copy_on_write()
        return f"{copied} {reason!r}"

    message = _in_forked_child(child)
    if "failed" in message:
        pytest.skip(f"MADV_POPULATE_WRITE unsupported here: {message}")
    lo, hi = block.ctypes.data, block.ctypes.data + block.nbytes
    shared = sum(min(a + n, hi) - max(a, lo) for a, n in _shared_runs(page) if a < hi and a + n > lo)
    assert shared <= 2 * page  # the child took copies: the block is this process's alone
    populated, _, reason = break_copy_on_write(exclusive=True)
    assert reason == "" and populated >= block.nbytes
    assert (block == np.arange(float(block.size))).all()
    if frames.any():  # readable with CAP_SYS_ADMIN only: the same physical pages, no copy
        # (of the pages wholly inside the block: the first and last may hold other objects,
        # which this process or the child's exit may write to, and so copy, meanwhile)
        inner = _inner_pages(block)
        assert (_frames(block)[inner] == frames[inner]).all()
