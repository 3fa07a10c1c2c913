"""The machine a benchmark ran on: its CPU and the versions of the packages that set the speed.

Every benchmark report prints :func:`format_machine_header` above its figures and JSON outputs
carry :func:`machine_header` as their ``"machine"`` field, so that a figure is never read
without the CPU it was measured on (a tick's cost differs by 2x between CPUs of the same
instruction set, and the compiled kernels use AVX2 / AVX-512 where the CPU has them).

The CPU is read from ``/proc/cpuinfo`` on Linux; elsewhere (or where that file cannot be read)
from :mod:`platform`, its flags then unknown (None), never guessed.
"""

from __future__ import annotations

import os
import platform
import sys
from importlib import metadata

__all__ = ["PACKAGES", "cpu_info", "format_machine_header", "machine_header", "package_versions"]

#: package label -> the distributions that provide it (the first installed one is reported)
PACKAGES: dict[str, tuple[str, ...]] = {
    "numpy": ("numpy",),
    "pinocchio": ("pin", "pinocchio"),
    "mujoco": ("mujoco",),
    "daqp": ("daqp",),
    "numba": ("numba",),
    "placo": ("placo",),
}

#: the /proc/cpuinfo flags reported (AVX-512: every ``avx512*`` flag the CPU lists)
_FLAGS = ("avx", "avx2", "fma")


def _usable_cpus() -> int | None:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None


def _parse_cpuinfo(text: str) -> dict:
    """Model name, physical cores and flags from the text of ``/proc/cpuinfo``."""
    model, flags, processors = None, None, 0
    cores: set[tuple[str, str]] = set()
    physical, core = "0", None
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            continue
        key, value = key.strip(), value.strip()
        if key == "processor":
            processors += 1
            physical, core = "0", None
        elif key == "model name" and model is None:
            model = value
        elif key == "physical id":
            physical = value
        elif key == "core id":
            core = value
            cores.add((physical, core))
        elif key in ("flags", "Features") and flags is None:  # x86, ARM
            flags = set(value.split())
    return {"model": model, "processors": processors or None,
            "physical_cores": len(cores) or None, "flags": flags}


def cpu_info(cpuinfo_path: str = "/proc/cpuinfo") -> dict:
    """The CPU: ``model``, ``logical_cpus`` (``os.cpu_count()``), ``usable_cpus`` (this
    process's affinity set), ``physical_cores``, ``avx``/``avx2``/``fma`` (True/False),
    ``avx512`` (the AVX-512 flags listed, [] for none), ``source`` (where it was read).

    Where ``cpuinfo_path`` cannot be read, the model is :func:`platform.processor` (or the
    machine's architecture) and every flag and the core count is None (unknown).
    """
    info: dict = {"model": None, "logical_cpus": os.cpu_count(), "usable_cpus": _usable_cpus(),
                  "physical_cores": None, **{flag: None for flag in _FLAGS}, "avx512": None,
                  "machine": platform.machine() or None, "source": cpuinfo_path}
    try:
        with open(cpuinfo_path, encoding="utf-8", errors="replace") as f:
            parsed = _parse_cpuinfo(f.read())
    except OSError:
        parsed = None
    if parsed is None or parsed["model"] is None and parsed["flags"] is None:
        info["model"] = platform.processor() or platform.machine() or "unknown"
        info["source"] = "platform"
        return info
    info["model"] = parsed["model"] or platform.processor() or platform.machine() or "unknown"
    info["physical_cores"] = parsed["physical_cores"]
    flags = parsed["flags"]
    if flags is not None:
        info.update({flag: flag in flags for flag in _FLAGS})
        info["avx512"] = sorted(f for f in flags if f.startswith("avx512"))
    return info


def package_versions(packages: dict[str, tuple[str, ...]] | None = None) -> dict[str, str | None]:
    """``python`` and each of ``packages`` (default :data:`PACKAGES`) -> its installed version,
    None where it is not installed. Reads the installed metadata only (imports nothing)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for label, distributions in (PACKAGES if packages is None else packages).items():
        out[label] = None
        for dist in distributions:
            try:
                out[label] = metadata.version(dist)
                break
            except metadata.PackageNotFoundError:
                continue
    return out


def _compiler_cpu() -> str | None:
    """The CPU name LLVM compiles numba's kernels for (None where llvmlite is not loaded)."""
    binding = sys.modules.get("llvmlite.binding")
    if binding is None:
        return None
    try:
        return str(binding.get_host_cpu_name())
    except Exception:  # noqa: BLE001 - llvmlite's API: unknown, not a failed benchmark
        return None


def machine_header(cpuinfo_path: str = "/proc/cpuinfo") -> dict:
    """The machine a benchmark runs on, JSON-ready: ``cpu`` (:func:`cpu_info`),
    ``compiler_cpu`` (the CPU numba's kernels are compiled for, where numba is loaded),
    ``platform`` (OS and kernel), ``packages`` (:func:`package_versions`)."""
    return {"cpu": cpu_info(cpuinfo_path), "compiler_cpu": _compiler_cpu(),
            "platform": platform.platform(), "packages": package_versions()}


def _yes_no(value: bool | None) -> str:
    return "unknown" if value is None else "yes" if value else "no"


def format_machine_header(header: dict | None = None) -> str:
    """Two lines for a benchmark's report: the CPU, then the package versions (``header``:
    a :func:`machine_header`; None: this machine's)."""
    header = machine_header() if header is None else header
    cpu = header["cpu"]
    cores = [f"{cpu['logical_cpus']} CPUs" if cpu.get("logical_cpus") else "CPUs unknown"]
    if cpu.get("physical_cores"):
        cores.append(f"{cpu['physical_cores']} cores")
    if cpu.get("usable_cpus") is not None and cpu["usable_cpus"] != cpu.get("logical_cpus"):
        cores.append(f"{cpu['usable_cpus']} usable")
    avx512 = cpu.get("avx512")
    avx512_text = ("unknown" if avx512 is None else
                   f"yes ({', '.join(avx512)})" if avx512 else "no")
    compiled = f"; kernels compiled for {header['compiler_cpu']}" if header.get("compiler_cpu") \
        else ""
    versions = "  ".join(f"{name} {version or 'not installed'}"
                           for name, version in header["packages"].items())
    return (f"machine: {cpu['model']} ({', '.join(cores)}; AVX2 {_yes_no(cpu.get('avx2'))}, "
            f"FMA {_yes_no(cpu.get('fma'))}, AVX-512 {avx512_text}){compiled}\n"
            f"packages: {versions}  ({header.get('platform', platform.platform())})")
