"""Smoke test of benchmarks/placo_peer.py: the worker machinery for a few ticks (no timings
asserted). The placo side runs where a placo venv exists (``$HIDYN_PLACO_VENV`` or the default
``.venv-placo``; CI makes one from PyPI)."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "placo_peer.py"
HIDYN_TREE = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("placo_peer", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("placo_peer", module)
    spec.loader.exec_module(module)
    return module


pp = _load()


def _placo_venv() -> Path | None:
    venv = Path(os.environ.get(pp.PLACO_VENV_ENV, pp.DEFAULT_PLACO_VENV))
    return venv if pp.placo_python(venv).exists() else None


def test_schedule_interleaves_a_b_b_a_after_warmup():
    sched = pp.block_schedule(2, 10, 3, ("hidyn", "placo"))
    assert sched[:2] == [("hidyn", 0, 2, False), ("placo", 0, 2, False)]
    timed = [(n, a, b) for n, a, b, t in sched if t]
    assert [n for n, _, _ in timed] == ["hidyn", "placo", "placo", "hidyn"] * 2
    # every timed tick once per controller, in sequence order
    for name in ("hidyn", "placo"):
        ticks = [k for n, a, b in timed if n == name for k in range(a, b)]
        assert ticks == list(range(2, 12))


def test_mapping_uses_hidyn_gains_and_relative_weights():
    from hidyn.controller.paper_stacks import StackGains
    from hidyn.model.robots import load_robot

    robot = load_robot("sarcos-lower-body")
    gains = StackGains()
    m = pp.placo_mapping(robot, gains)
    assert m["base_frame"] == "pelvis"
    assert [c["frame"] for c in m["contacts"]] == [c.frame for c in robot.contacts]
    assert m["contacts"][0]["length"] == pytest.approx(robot.contacts[0].length
                                                       - 2 * gains.cop_margin)
    assert m["mu"] == gains.mu
    assert m["com"]["weight"] == pytest.approx(robot.total_mass ** 2)
    assert m["posture"]["weight"] == pytest.approx(gains.posture_weight ** 2)
    assert m["weight_tangentials"] == 0.0
    np.testing.assert_allclose(m["base_rotation_ref"], np.eye(3), atol=1e-12)
    assert "<visual" not in pp._strip_geometry(robot.urdf_xml)
    assert "<joint" in pp._strip_geometry(robot.urdf_xml)


def test_missing_venv_says_how_to_create_it(tmp_path, capsys):
    code = pp.main(["--placo-venv", str(tmp_path / "nope"), "--ticks", "1"])
    assert code == 2
    err = capsys.readouterr().err
    assert "no placo venv" in err and "--setup" in err and "placo==0.10.2" in err
    assert pp.setup_commands(tmp_path / "v")[1][-1] == "placo==0.10.2"


def test_hidyn_worker_runs_the_sequence_in_blocks():
    r = pp.bench_robot("sarcos-lower-body", ticks=6, block=4, warmup=2, seed=0,
                       placo_venv=None, hidyn_path=HIDYN_TREE)
    h = r["controllers"]["hidyn"]
    assert h["wall"]["samples"] == 6 and len(h["wall_samples_us"]) == 6
    assert all(x > 0 for x in h["wall_samples_us"] + h["cpu_samples_us"])
    assert h["not_ok_ticks"] == 0
    assert h["setup"]["build_s"] > 0
    assert Path(h["setup"]["hidyn"]) == HIDYN_TREE / "hidyn"
    tau0 = np.array(r["tau0"]["hidyn"])
    # double support at the reference posture: the knees carry the weight
    assert tau0.shape == (14,) and np.isfinite(tau0).all() and np.abs(tau0).max() > 5.0
    assert "hidyn" in pp.report([r], "header")


@pytest.mark.skipif(_placo_venv() is None, reason="no placo venv (python benchmarks/placo_peer.py "
                                                  "--setup, or set $HIDYN_PLACO_VENV)")
def test_placo_worker_agrees_with_hidyn_at_tick0():
    r = pp.bench_robot("sarcos-lower-body", ticks=4, block=2, warmup=1, seed=0,
                       placo_venv=_placo_venv(), hidyn_path=HIDYN_TREE)
    p = r["controllers"]["placo"]
    assert p["wall"]["samples"] == 4 and p["not_ok_ticks"] == 0
    tau_h, tau_p = np.array(r["tau0"]["hidyn"]), np.array(r["tau0"]["placo"])
    # same gravity compensation (knees ~27 N m); the contact-force split differs by a few N m
    assert np.abs(tau_h - tau_p).max() < 0.25 * np.abs(tau_h).max()
    assert r["sanity"]["tick0_max_abs_tau_diff"] == pytest.approx(np.abs(tau_h - tau_p).max())
    assert "hidyn/placo" in pp.report([r], "header")


def test_the_report_and_its_json_state_the_machine(tmp_path, capsys):
    import json

    from hidyn.tools.machine import package_versions

    out = tmp_path / "peer.json"
    assert pp.main(["--hidyn-only", "--robots", "sarcos-lower-body", "--ticks", "3", "--block",
                    "3", "--warmup", "1", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("machine: ") and "\npackages: python " in text
    machine = json.loads(out.read_text())["machine"]
    assert machine["packages"] == package_versions() and machine["cpu"]["model"]
    assert "placo_venv" not in machine  # no placo run: no placo venv to describe
