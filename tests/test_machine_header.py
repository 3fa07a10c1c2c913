"""Tests of hidyn.tools.machine: the CPU and package versions every benchmark report states,
read from /proc/cpuinfo where there is one and reported as unknown (not guessed) elsewhere."""

from __future__ import annotations

import json
import platform
import sys
from pathlib import Path

import numpy as np
import pytest

from hidyn.tools import machine

#: two sockets of a 2-core Xeon with AVX-512, hyper-threaded (8 logical CPUs)
_XEON = "".join(
    f"processor\t: {4 * socket + 2 * core + thread}\nvendor_id\t: GenuineIntel\n"
    f"model name\t: Intel(R) Xeon(R) Gold 6148 CPU @ 2.40GHz\nphysical id\t: {socket}\n"
    f"core id\t\t: {core}\ncpu cores\t: 2\n"
    "flags\t\t: fpu sse2 avx fma avx2 avx512f avx512dq avx512bw avx512vl\n\n"
    for socket in (0, 1) for core in (0, 1) for thread in (0, 1))

_EPYC = ("processor\t: 0\nmodel name\t: AMD EPYC 7B13\nphysical id\t: 0\ncore id\t\t: 0\n"
         "flags\t\t: fpu sse2 avx fma avx2\n\n"
         "processor\t: 1\nmodel name\t: AMD EPYC 7B13\nphysical id\t: 0\ncore id\t\t: 1\n"
         "flags\t\t: fpu sse2 avx fma avx2\n")


def _cpuinfo(tmp_path: Path, text: str) -> str:
    path = tmp_path / "cpuinfo"
    path.write_text(text)
    return str(path)


def test_an_avx512_cpu_is_told_with_its_flags_and_cores(tmp_path) -> None:
    cpu = machine.cpu_info(_cpuinfo(tmp_path, _XEON))
    assert cpu["model"] == "Intel(R) Xeon(R) Gold 6148 CPU @ 2.40GHz"
    assert cpu["physical_cores"] == 4  # (socket, core) pairs, not the 8 hyper-threads
    assert (cpu["avx"], cpu["avx2"], cpu["fma"]) == (True, True, True)
    assert cpu["avx512"] == ["avx512bw", "avx512dq", "avx512f", "avx512vl"]
    assert cpu["source"].endswith("cpuinfo")
    text = machine.format_machine_header({**machine.machine_header(), "cpu": cpu})
    assert "Intel(R) Xeon(R) Gold 6148" in text and "4 cores" in text
    assert "AVX-512 yes (avx512bw, avx512dq, avx512f, avx512vl)" in text


def test_an_avx2_cpu_without_avx512_says_no(tmp_path) -> None:
    cpu = machine.cpu_info(_cpuinfo(tmp_path, _EPYC))
    assert (cpu["model"], cpu["physical_cores"]) == ("AMD EPYC 7B13", 2)
    assert cpu["avx2"] is True and cpu["avx512"] == []
    text = machine.format_machine_header({**machine.machine_header(), "cpu": cpu})
    assert "AMD EPYC 7B13" in text and "AVX2 yes" in text and "AVX-512 no" in text


def test_a_cpu_without_avx2_says_so(tmp_path) -> None:
    cpu = machine.cpu_info(_cpuinfo(tmp_path, "processor\t: 0\nmodel name\t: Intel(R) Core(TM) "
                                              "i7-2600 CPU\nflags\t\t: fpu sse2 avx\n"))
    assert (cpu["avx"], cpu["avx2"], cpu["fma"], cpu["avx512"]) == (True, False, False, [])


def test_without_cpuinfo_the_flags_are_unknown_not_guessed(tmp_path) -> None:
    cpu = machine.cpu_info(str(tmp_path / "missing"))
    assert cpu["source"] == "platform" and cpu["model"]
    assert cpu["avx2"] is cpu["fma"] is cpu["avx512"] is cpu["physical_cores"] is None
    text = machine.format_machine_header({**machine.machine_header(), "cpu": cpu})
    assert "AVX2 unknown" in text and "AVX-512 unknown" in text


def test_the_package_versions_are_the_installed_ones() -> None:
    versions = machine.package_versions()
    assert list(versions) == ["python", *machine.PACKAGES]
    assert versions["python"] == platform.python_version()
    assert versions["numpy"] == np.__version__
    import mujoco
    import pinocchio

    assert versions["mujoco"] == mujoco.__version__
    assert versions["pinocchio"] == pinocchio.__version__
    assert machine.package_versions({"nothing": ("no-such-distribution-here",)})["nothing"] is None


def test_the_header_is_json_and_names_this_machine() -> None:
    header = json.loads(json.dumps(machine.machine_header()))
    assert header.keys() == {"cpu", "compiler_cpu", "platform", "packages"}
    assert header["cpu"]["logical_cpus"] >= 1
    if sys.platform.startswith("linux") and Path("/proc/cpuinfo").exists():
        assert header["cpu"]["source"] == "/proc/cpuinfo"
        assert header["cpu"]["model"] and header["cpu"]["model"] != "unknown"
    text = machine.format_machine_header(header)
    first, second = text.splitlines()
    assert first.startswith(f"machine: {header['cpu']['model']} (")
    assert f"numpy {np.__version__}" in second and f"python {platform.python_version()}" in second


@pytest.mark.parametrize("text", ["", "garbage without colons\n", "processor\t: 0\n"])
def test_an_unreadable_cpuinfo_falls_back(tmp_path, text: str) -> None:
    cpu = machine.cpu_info(_cpuinfo(tmp_path, text))
    assert cpu["model"] and cpu["avx2"] is None and cpu["avx512"] is None


def test_the_bench_reports_state_the_machine(tmp_path, capsys) -> None:
    from hidyn.cli import main

    out = tmp_path / "hqp.json"
    assert main(["bench", "hqp", "--ticks", "5", "--json", str(out)]) == 0
    first, second = capsys.readouterr().out.splitlines()[:2]
    assert first.startswith("machine: ") and second.startswith("packages: python ")
    machine_json = json.loads(out.read_text())["machine"]
    assert machine_json["cpu"] == json.loads(json.dumps(machine.cpu_info()))
    assert machine_json["packages"] == machine.package_versions()

