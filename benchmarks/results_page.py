"""Write the documentation's results page, ``docs/results.md``, from measurements run now.

    python benchmarks/results_page.py --quick      # about 3-5 minutes on 2 cores
    python benchmarks/results_page.py              # longer runs, all scenarios, Fig. 3

Every figure on the page comes from a command this script runs on this machine, and the page
names the command beside it, so that a figure can be reproduced on its own:

* ``hidyn bench controller``: the control tick of the paper's stacks, reduced and full
  formulation (Tables I-IV);
* ``hidyn bench hqp``: the cascade alone against the straightforward one;
* ``python benchmarks/placo_peer.py``: the Table II tick against placo 0.10.2 (only if its venv
  is there: ``--placo-venv``, ``$HIDYN_PLACO_VENV``, ``.venv-placo`` or the CI's cache; the
  page says when it was not);
* ``hidyn compare``: the experiments of Sect. IV for hidyn and the paper's baseline (quick:
  push and track at their full length; otherwise every scenario);
* ``hidyn sweep fig3`` (not with ``--quick``): Fig. 3, reduced vs full solve time over the
  stepping motion.

The page starts with the machine (CPU model, cores, AVX2/AVX-512), the git commit and the
package versions, and says which mode made it. Timings are thread CPU time per tick unless
the column says wall time: on a shared machine preemption inflates wall times, not CPU time.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "results.md"
PACKAGES = ("numpy", "scipy", "pin", "mujoco", "daqp", "numba")

# the paper's figures this page compares with (Herzog et al., IROS 2014)
PAPER_TRACKING_RMSE_MM = 5.8  # Table III / Fig. 6, CoM tracking at 0.3 Hz, real robot
PAPER_COP_ERROR_MM = 20.0  # Sect. IV: predicted vs measured CoP, "about 2 cm"
PAPER_REDUCTION = 0.40  # Fig. 3: the reduced formulation takes ~40 % less time, worst case
STRONG_PUSH_NS = 12.0  # a forward push [N s] hidyn stands and the baseline does not


def machine() -> dict:
    """CPU model, cores, vector extensions, load, commit and package versions."""
    model, flags = platform.processor() or "unknown", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
    except OSError:
        pass
    git = ["git", "-C", str(ROOT)]
    try:
        commit = subprocess.run(git + ["rev-parse", "--short=12", "HEAD"], check=True,
                                capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(git + ["status", "--porcelain", "--untracked-files=no"],
                               check=True, capture_output=True, text=True).stdout.strip()
        commit += " (with uncommitted changes)" if dirty else ""
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    versions = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return {
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": model,
        "cores": os.cpu_count(),
        "usable_cores": len(os.sched_getaffinity(0)),
        "avx2": "avx2" in flags, "fma": "fma" in flags, "avx512f": "avx512f" in flags,
        "commit": commit,
        "versions": versions,
        "load": os.getloadavg(),
    }


def run(cmd: list[str], log: list[str]) -> float:
    """Run ``cmd`` from the project root with this tree first on the path; its wall time [s]."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    shown = " ".join(cmd).replace(sys.executable, "python")
    print(f"$ {shown}", flush=True)
    t0 = time.perf_counter()
    result = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, check=False)
    elapsed = time.perf_counter() - t0
    log.append(f"$ {shown}\n{result.stdout}{result.stderr}")
    if result.returncode != 0:
        raise RuntimeError(f"{shown} failed ({result.returncode}):\n{result.stderr[-2000:]}")
    print(f"  {elapsed:.0f} s", flush=True)
    return elapsed


def placo_venv(given: str | None) -> Path | None:
    """The placo venv: the option, $HIDYN_PLACO_VENV, .venv-placo, or the CI's cache."""
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    for candidate in (given, os.environ.get("HIDYN_PLACO_VENV"), ROOT / ".venv-placo",
                      cache / "hidyn" / "placo-0.10.2"):
        if candidate and (Path(candidate) / "bin" / "python").exists():
            return Path(candidate)
    return None


def us(stats: dict, key: str = "median_us") -> str:
    return f"{stats[key]:.0f}"


def ms(stats: dict, key: str = "median_us") -> str:
    return f"{stats[key] / 1e3:.3f}"


def measure(args, tmp: Path, log: list[str]) -> dict:
    py = sys.executable
    ticks = 1000 if args.quick else 5000
    out: dict = {}
    cmd = [py, "-m", "hidyn.cli", "bench", "controller", "--ticks", str(ticks)]
    run(cmd + ["--json", str(tmp / "controller.json")], log)
    out["controller"] = (json.loads((tmp / "controller.json").read_text()), cmd)
    cmd = [py, "-m", "hidyn.cli", "bench", "hqp", "--ticks", str(ticks)]
    run(cmd + ["--json", str(tmp / "hqp.json")], log)
    out["hqp"] = (json.loads((tmp / "hqp.json").read_text()), cmd)
    venv = placo_venv(args.placo_venv)
    if venv is not None:
        cmd = [py, "benchmarks/placo_peer.py", "--ticks", str(1000 if args.quick else 4000)]
        run(cmd + ["--placo-venv", str(venv), "--json", str(tmp / "placo.json")], log)
        out["placo"] = (json.loads((tmp / "placo.json").read_text()), cmd)
    scenarios = "push,track" if args.quick else "all"
    cmd = [py, "-m", "hidyn.cli", "compare", "--controllers", "hidyn,baseline"]
    if scenarios != "all":
        cmd += ["--scenarios", scenarios]
    run(cmd + ["--out", str(tmp / "compare.json")], log)
    out["compare"] = (json.loads((tmp / "compare.json").read_text()), cmd)
    for controller in ("hidyn", "baseline"):  # the push the baseline no longer stands
        cmd = [py, "-m", "hidyn.cli", "run", "push", "--impulse", str(STRONG_PUSH_NS),
               "--controller", controller, "--no-plots"]
        run(cmd + ["--out", str(tmp / f"push-{controller}")], log)
        out[f"strong-push/{controller}"] = (
            json.loads((tmp / f"push-{controller}" / "metrics.json").read_text()), cmd)
    if not args.quick:
        cmd = [py, "-m", "hidyn.cli", "sweep", "fig3"]
        run(cmd + ["--out", str(tmp / "fig3")], log)
        out["fig3"] = (json.loads((tmp / "fig3" / "fig3.json").read_text()), cmd)
    return out


def shown(cmd: list[str]) -> str:
    """A command as a user types it: the CLI as ``hidyn``, the interpreter as ``python``."""
    text = " ".join(cmd).replace(f"{sys.executable} -m hidyn.cli", "hidyn")
    return f"`{text.replace(sys.executable, 'python')}`"


def config(data: dict, stack: str, formulation: str) -> dict:
    return next(c for c in data["configurations"]
                if c["stack"] == stack and c["formulation"] == formulation)


def page(m: dict, r: dict, args) -> str:
    mode = ("quick (`--quick`: 1000 ticks per benchmark; the push and tracking experiments "
            "only; no Fig. 3 sweep)" if args.quick
            else "full (5000 ticks per benchmark, every experiment, the Fig. 3 sweep)")
    v = m["versions"]
    flags = ", ".join(f"{name} {'yes' if m[key] else 'no'}"
                      for name, key in (("AVX2", "avx2"), ("FMA", "fma"), ("AVX-512", "avx512f")))
    lines = [
        "# Results",
        "",
        "<!-- written by benchmarks/results_page.py; run it again instead of editing this page -->",
        "",
        ("What hidyn measures today on one machine, next to the paper (Herzog et al., IROS 2014) "
        "and the peers it is compared with. This page is written by "
        f"`python benchmarks/results_page.py{' --quick' if args.quick else ''}`, which runs "
        "every command named below and formats what they print; run it on your machine to get "
        "your figures."),
        "",
        "| | |",
        "| --- | --- |",
        f"| date | {m['date']} |",
        f"| mode | {mode} |",
        f"| CPU | {m['cpu']} |",
        f"| cores | {m['cores']} ({m['usable_cores']} usable) |",
        f"| vector extensions | {flags} |",
        f"| load average at the start / end | {m['load'][0]:.1f} / {m['load_end'][0]:.1f} |",
        f"| git commit | `{m['commit']}` |",
        "| packages | " + ", ".join(f"{k} {v[k]}" for k in ("python", *PACKAGES)) + " |",
        f"| script run time | {m['elapsed_s'] / 60:.1f} min |",
        "",
        ("Timings are thread CPU time per tick (median / p99) unless a column says wall time; "
        "preemption on a shared machine inflates wall times and their tails, not CPU time."),
        "",
    ]
    ctrl, ctrl_cmd = r["controller"]
    hqp, hqp_cmd = r["hqp"]
    cmp_, cmp_cmd = r["compare"]
    t2 = config(ctrl, "table2-balance", "reduced")
    t1r, t1f = config(ctrl, "table1-stepping", "reduced"), config(ctrl, "table1-stepping", "full")
    saving = 1.0 - t1r["cpu"]["median_us"] / t1f["cpu"]["median_us"]

    def metric(scenario: str, controller: str, key: str, scale: float = 1e3) -> str:
        value = cmp_.get(f"sarcos-lower-body/{scenario}/{controller}", {}).get(key)
        return "-" if value is None else f"{scale * value:.1f}"

    def stood(scenario: str, controller: str) -> str:
        mm = cmp_.get(f"sarcos-lower-body/{scenario}/{controller}", {})
        if "fell" not in mm:
            return "-"
        return f"fell at {mm['fall_time_s']:.2f} s" if mm["fell"] else "stood"

    def strong(controller: str) -> str:
        mm = r[f"strong-push/{controller}"][0]
        if mm["fell"]:
            return f"fell at {mm['fall_time_s']:.2f} s"
        return f"stood, {1e3 * mm['max_com_deviation_m']:.1f}"

    push = cmp_.get("sarcos-lower-body/push/hidyn", {})
    impulse = push.get("impulse_ns", 8.0)
    placo_cmd = shown(r["placo"][1]) if "placo" in r else "`python benchmarks/placo_peer.py`"
    strong_cmd = shown(["C" if c == "hidyn" else c for c in r["strong-push/hidyn"][1]])
    dev = "max_com_deviation_m"
    rows = [  # what, paper, hidyn, peer, command
        ("Table II control tick, `sarcos-lower-body` (state, rows, cascade, torques) [ms]",
         "runs at 1 kHz (1 ms)", f"{ms(t2['cpu'])} / {ms(t2['cpu'], 'p99_us')}",
         _placo_cell(r), f"{shown(ctrl_cmd)}, {placo_cmd}"),
        ("reduced vs full formulation, Table I tick on `sarcos-full`",
         f"about {100 * PAPER_REDUCTION:.0f} % less time in the worst case (Fig. 3)",
         f"{100 * saving:.0f} % less at the median ({ms(t1r['cpu'])} vs {ms(t1f['cpu'])} ms)",
         "-", shown(ctrl_cmd)),
        ("cascade on a Table III-shaped hierarchy [us], wall", "-", us(hqp["hidyn"]),
         (f"straightforward cascade {us(hqp['straightforward'])} "
         f"({hqp['ratio_median']:.1f}x)"), shown(hqp_cmd)),
        (f"push of {impulse:.0f} N s at the pelvis: max CoM deviation [mm]", "-",
         f"{stood('push', 'hidyn')}, {metric('push', 'hidyn', dev)}",
         f"baseline: {stood('push', 'baseline')}, {metric('push', 'baseline', dev)}",
         shown(cmp_cmd)),
        (f"push of {STRONG_PUSH_NS:.0f} N s forward: max CoM deviation [mm]", "-",
         strong("hidyn"), f"baseline: {strong('baseline')}",
         f"{strong_cmd} with C = hidyn, baseline"),
        ("CoM tracking RMSE at 0.3 Hz (Table III) [mm]", f"{PAPER_TRACKING_RMSE_MM} (robot)",
         metric("track", "hidyn", "com_rmse_m"),
         f"baseline: {metric('track', 'baseline', 'com_rmse_m')}", shown(cmp_cmd)),
        ("CoP prediction error, tracking [mm]", f"about {PAPER_COP_ERROR_MM:.0f} (robot)",
         metric("track", "hidyn", "cop_prediction_error_m"),
         f"baseline: {metric('track', 'baseline', 'cop_prediction_error_m')}", shown(cmp_cmd)),
    ]
    lines += [
        "## Headline: the paper, hidyn and its peers",
        "",
        "| what | paper | hidyn | peer | command |",
        "| --- | --- | --- | --- | --- |",
        *("| " + " | ".join(row) + " |" for row in rows),
        "",
        ("The paper's figures are from the real Sarcos robot; hidyn's from MuJoCo under real "
        "conditions (sensor noise, an estimated base, +2 kg unmodelled on the pelvis, joint "
        "friction, the hydraulic torque loop of Eq. 15, one tick of delay), seed 0. The "
        "baseline is the paper's: inverse dynamics for the desired motion, then the contact "
        "forces optimised for that motion, without strict priorities "
        "(`--controller baseline`)."),
        "",
    ]
    lines += _controller_section(ctrl, ctrl_cmd) + _hqp_section(hqp, hqp_cmd)
    lines += _placo_section(r, args)
    lines += _compare_section(cmp_, cmp_cmd)
    if "fig3" in r:
        lines += _fig3_section(*r["fig3"])
    lines += [
        "## Not run by this script",
        "",
        ("Longer runs give the figures on their own pages, with the commands that measured them: "
        "the balance envelope (`hidyn sweep envelope`, [Balance](balance.md)), every robot in "
        "every scenario (`hidyn compare --robot R`, [Experiments](experiments.md)), the "
        "reliability runs (`hidyn fuzz`, `hidyn soak`, [Experiments](experiments.md#reliability)) "
        "and the controller against a driver at 1 kHz wall clock (`hidyn control`, "
        "[Robot drivers](robot-driver.md#measured))."),
        "",
    ]
    return "\n".join(lines)


def _placo_cell(r: dict) -> str:
    if "placo" not in r:
        return "placo 0.10.2: not measured (no placo venv)"
    sarcos = next(x for x in r["placo"][0]["robots"] if x["robot"] == "sarcos-lower-body")
    c = sarcos["controllers"]["placo"]["cpu"]
    return f"placo 0.10.2 (one weighted QP): {ms(c)} / {ms(c, 'p99_us')}"


def _controller_section(data: dict, cmd: list[str]) -> list[str]:
    lines = [
        "## The control tick",
        "",
        (f"{shown(cmd)}: `Controller.step` (Pinocchio, rows, cascade, torques) over a standing "
        "sequence with small joint motions and a moving CoM target; thread CPU time, "
        "wall-time median beside it [ms]."),
        "",
        ("| stack | robot | formulation | QP variables | median | p99 | wall median "
        "| QPs per tick |"),
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for c in data["configurations"]:
        lines.append(f"| {c['stack']} | {c['robot']} | {c['formulation']} | {c['variables']} | "
                     f"{ms(c['cpu'])} | {ms(c['cpu'], 'p99_us')} | {ms(c['total'])} | "
                     f"{c['qp_solves_per_tick']:.2f} |")
    return lines + [""]


def _hqp_section(data: dict, cmd: list[str]) -> list[str]:
    p = data["problem"]
    return [
        "## The cascade alone",
        "",
        (f"{shown(cmd)}: a Table III-shaped hierarchy (n = {p['n']}, {p['levels']} levels, "
        f"{p['inequalities']} inequality rows), hidyn's cascade against the straightforward one "
        "(an SVD nullspace per level and a QP wherever there are inequalities, "
        "`hidyn.testing.naive_cascade`), wall time per solve [us]."),
        "",
        "| cascade | median | p99 | max |",
        "| --- | ---: | ---: | ---: |",
        (f"| hidyn, warm-started from the last tick | {us(data['hidyn'])} | "
        f"{us(data['hidyn'], 'p99_us')} | {us(data['hidyn'], 'max_us')} |"),
        (f"| straightforward | {us(data['straightforward'])} | "
        f"{us(data['straightforward'], 'p99_us')} | {us(data['straightforward'], 'max_us')} |"),
        "",
        (f"Median speed-up {data['ratio_median']:.1f}x; QPs per tick "
        f"{data['mean_qp_solves_per_tick']:.2f}; largest difference of the solutions "
        f"{data['max_abs_difference_y']:.1e}."),
        "",
    ]


def _placo_section(r: dict, args) -> list[str]:
    lines = ["## Against placo", ""]
    if "placo" not in r:
        return lines + [
            ("Not measured: no placo venv was found (`python benchmarks/placo_peer.py --setup` "
            "creates one)."), ""]
    data, cmd = r["placo"]
    lines += [
        (f"{shown(cmd)}: the Table II tick against placo {data['placo_version']}'s "
        "`DynamicsSolver` (C++, one weighted QP), both workers on one CPU, blocks interleaved "
        f"{data['order']}, the same states and CoM targets (`benchmarks/README.md` in the "
        "repository maps the tasks of one onto the other)."),
        "",
        "| robot | hidyn median / p99 [us] | placo median / p99 [us] | hidyn / placo, median |",
        "| --- | ---: | ---: | ---: |",
    ]
    for x in data["robots"]:
        h, p = x["controllers"]["hidyn"]["cpu"], x["controllers"]["placo"]["cpu"]
        lines.append(f"| {x['robot']} | {us(h)} / {us(h, 'p99_us')} | {us(p)} / "
                     f"{us(p, 'p99_us')} | {h['median_us'] / p['median_us']:.2f} |")
    return lines + [""]


def _compare_section(data: dict, cmd: list[str]) -> list[str]:
    from hidyn.tools.compare import table

    rows = [(*key.split("/"), m) for key, m in data.items()]
    return [
        "## Experiments",
        "",
        (f"{shown(cmd)}: the scenarios of Sect. IV under real conditions, seed 0, each at its "
        "own length. The cycle column is the controller's wall time in the loop, and the "
        "realtime factor is the whole simulated loop's (the plant too), so both move with the "
        "machine's load; the balance columns do not. The columns are explained on the "
        "[Experiments](experiments.md#metrics) page."),
        "",
        *table(rows),
        "",
    ]


def _fig3_section(data: dict, cmd: list[str]) -> list[str]:
    r, f = data["reduced_cpu_ms"], data["full_cpu_ms"]
    return [
        "## Fig. 3: reduced vs full",
        "",
        (f"{shown(cmd)}: the stepping motion of Table I on `sarcos-full` "
        f"({data['ticks']} ticks); at every tick both formulations solve the same problem from "
        "the same state, thread CPU time of the cascade [ms]."),
        "",
        "| formulation | median | p99 | max |",
        "| --- | ---: | ---: | ---: |",
        f"| reduced (Eq. 14) | {r['median']:.3f} | {r['p99']:.3f} | {r['max']:.3f} |",
        f"| full | {f['median']:.3f} | {f['p99']:.3f} | {f['max']:.3f} |",
        "",
        (f"Full / reduced: median {data['cpu_ratio_full_over_reduced_median']:.2f}, worst tick "
        f"{data['cpu_ratio_full_over_reduced_max']:.2f} "
        f"({data['cpu_reduction_of_max_percent']:.0f} % less time in the worst case with the "
        "reduction; the paper: about 40 %). The worst tick of a run on a shared machine can be "
        "the machine's; `--repeats` solves each tick several times and keeps the fastest too."),
        "",
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true",
                        help="short runs (a few minutes): 1000 ticks, push and track only")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="the page to write")
    parser.add_argument("--placo-venv", help="the placo venv (default: found, see the docstring)")
    parser.add_argument("--log", help="also write the commands' full output to this file")
    args = parser.parse_args(argv)
    m = machine()
    t0 = time.perf_counter()
    log: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        r = measure(args, Path(tmp), log)
    m["elapsed_s"] = time.perf_counter() - t0
    m["load_end"] = os.getloadavg()
    Path(args.out).write_text(page(m, r, args))
    if args.log:
        Path(args.log).write_text("\n".join(log))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
