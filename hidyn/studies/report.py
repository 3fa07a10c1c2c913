"""``hidyn report DIR``: one Markdown page from a study directory.

Reads what is there: ``envelope.json`` (table and polar plot per support phase, next to the
capture-point bound), ``results.parquet`` (per-controller outcome and per-cycle timing tables
of every episode), ``fig3.json`` / ``fig3.png`` (reduced vs full solve time). Writes
``DIR/report.md`` and the plots it links (``envelope_<support>.png``).
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from hidyn.errors import ConfigurationError


def plot_envelope(doc: dict, support: str, path: Path) -> Path | None:
    """Polar plot of the survived impulse per direction and controller, and the LIP bound."""
    entries = [e for e in doc.get("directions", []) if e["support"] == support]
    if not entries:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(5.2, 6.0))
    ax = fig.add_subplot(projection="polar")
    by_controller: dict[str, list[dict]] = defaultdict(list)
    for e in entries:
        by_controller[e["controller"]].append(e)

    def closed(values):
        return np.r_[values, values[:1]]

    first = max(by_controller.values(), key=len)
    first = sorted(first, key=lambda e: e["direction_deg"])
    theta = np.radians([e["direction_deg"] for e in first])
    dense = np.radians(np.arange(0.0, 360.0, 2.0))
    from hidyn.model.robots import load_robot
    from hidyn.studies.envelope import model_bound

    try:
        bound = model_bound(load_robot(doc["robot"]), support)
        ax.plot(closed(dense), closed([bound.impulse(np.degrees(t)) for t in dense]), "k--",
                lw=1.0, label="B0: LIP capture-point bound, no step")
        for n, style, label in ((1, "k-.", "B1: one step"), (None, "k:", "B∞: any steps")):
            ax.plot(closed(theta), closed([bound.step_impulse(np.degrees(t), n) for t in theta]),
                    style, lw=1.0, label=label)
    except Exception:  # noqa: BLE001 - the stored per-direction bounds are drawn instead
        ax.plot(closed(theta), closed([e["bound_ns"] for e in first]), "k--", lw=1.0,
                label="B0: LIP capture-point bound, no step")
        for key, style, label in (("step_bound_ns", "k-.", "B1: one step"),
                                  ("steps_bound_ns", "k:", "B∞: any steps")):
            if all(e.get(key) is not None for e in first):
                ax.plot(closed(theta), closed([e[key] for e in first]), style, lw=1.0,
                        label=label)
    for controller, rows in sorted(by_controller.items()):
        rows = sorted(rows, key=lambda e: e["direction_deg"])
        th = np.radians([e["direction_deg"] for e in rows])
        ax.plot(closed(th), closed([e["max_impulse_ns"] for e in rows]), marker="o", ms=3,
                label=rows[0].get("controller_label", controller))
    ax.set_title(f"largest survived impulse [N s], {support} support\n0 deg = forward, "
                 "90 deg = left", fontsize=9)
    ax.legend(loc="upper left", bbox_to_anchor=(-0.1, -0.08), fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def _fmt(x, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "–"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _model_bound(doc: dict, support: str):  # type: ignore[no-untyped-def]
    """The robot's bounds from its model (None when it cannot be loaded)."""
    from hidyn.model.robots import load_robot
    from hidyn.studies.envelope import model_bound

    try:
        return model_bound(load_robot(doc["robot"]), support)
    except Exception:  # noqa: BLE001 - the table shows "–" for B1 and B∞ then
        return None


def _envelope_section(doc: dict, out: Path) -> list[str]:
    lines = ["## Balance envelope", "",
             ("Largest push impulse survived per direction (bisection; double support: 0.1 s "
              "push, single support: half-sine push of 150 N peak), "
              "next to the linear-inverted-pendulum capture-point bounds J = m ω d "
              "(ω = sqrt(g / z_com)): B0 without a step (d = CoM projection to the "
              "support-polygon edge along the push), B1 with one step and B∞ with any number "
              "of steps (d = the push ray's exit from the N-step capture regions of Koolen et "
              "al. 2012, from the robot's step limits: the swing foot lifts at the push and "
              "lands after the minimum step time inside the step region)."), ""]
    for support, b in sorted(doc.get("bisection_by_support", {}).items()):
        resolution = (b["hi_ns"] - b["lo_ns"]) / 2 ** b["steps"]
        lines.append(f"{support} support: bisection on [{b['lo_ns']}, {b['hi_ns']}] N s in "
                     f"{b['steps']} steps (resolution {resolution:.2f} N s), "
                     f"{b.get('episode_duration_s')} s per episode at most.")
        if b.get("survival"):
            lines.append(f"Survived = {b['survival']} (episodes stop once judged).")
    lines.append("")
    for support, bound in sorted(doc.get("bounds", {}).items()):
        lines.append(f"Bound model ({support} support): m = {bound['mass_kg']:.1f} kg, "
                     f"z_com = {bound['com_height_m']:.3f} m, ω = {bound['omega_1_s']:.2f} 1/s.")
        steps = bound.get("step_limits")
        if steps:
            lines.append(f"Step limits ({support} support): forward {steps['forward']:.3f} m, "
                         f"backward {steps['backward']:.3f} m, sideways "
                         f"{steps['min_width']:.3f}-{steps['lateral']:.3f} m between the sole "
                         f"centres, minimum step time {steps['min_step_time']:.3f} s.")
        fw = bound.get("flywheel")
        if fw:
            lines.append(f"Flywheel bound ({support} support, Pratt et al. 2006): the {fw['body']} "
                         f"body spun by up to {fw['torque_nm']:.0f} N m through at most "
                         f"{np.degrees(fw['angle_rad']):.0f} deg adds "
                         "Δ = τ / (m g) (1 - exp(-ω T1))², T1 = sqrt(I θ / τ), to d.")
    lines.append("")
    supports = sorted({e["support"] for e in doc.get("directions", [])})
    for support in supports:
        entries = [e for e in doc["directions"] if e["support"] == support]
        controllers = sorted({e["controller"] for e in entries})
        labels = {e["controller"]: e.get("controller_label", e["controller"]) for e in entries}
        dirs = sorted({e["direction_deg"] for e in entries})
        table = {(e["controller"], e["direction_deg"]): e for e in entries}
        lines += [f"### {support} support", "",
                  "| direction [deg] | B0 [N s] | B1 [N s] | B∞ [N s] | flywheel bound [N s] | "
                  + " | ".join(f"{labels[c]} [N s] (ratio to B0)" for c in controllers) + " |",
                  "|---:|---:|---:|---:|---:|" + "---:|" * len(controllers)]
        model = _model_bound(doc, support)
        for d in dirs:
            cells = []
            bound_ns = flywheel_ns = step_ns = steps_ns = None
            for c in controllers:
                e = table.get((c, d))
                if e is None:
                    cells.append("–")
                    continue
                bound_ns = e["bound_ns"]
                flywheel_ns = e.get("flywheel_bound_ns")
                step_ns, steps_ns = e.get("step_bound_ns"), e.get("steps_bound_ns")
                flag = "" if e.get("monotone", True) is not False else (
                    f" †falls at {', '.join(f'{j:g}' for j in e.get('not_monotone_at', []))}")
                cells.append(f"{e['max_impulse_ns']:.1f} ({_fmt(e.get('ratio_to_bound'), 2)})"
                             + flag)
            if step_ns is None and model is not None and model.step_limits is not None:  # a document from before B1 and B∞
                step_ns, steps_ns = model.step_impulse(d, 1), model.step_impulse(d, None)
            lines.append(f"| {d:g} | {_fmt(bound_ns)} | {_fmt(step_ns)} | {_fmt(steps_ns)} | "
                         f"{_fmt(flywheel_ns)} | " + " | ".join(cells) + " |")
        means = []
        for c in controllers:
            r = [table[(c, d)].get("ratio_to_bound") for d in dirs if (c, d) in table]
            r = [x for x in r if x is not None]
            means.append(f"{np.mean(r):.2f}" if r else "–")
        lines.append("| mean ratio | | | | | " + " | ".join(means) + " |")
        if any(e.get("monotone", True) is False for e in entries):
            lines.append("")
            lines.append("† survival is not monotone in the impulse there: a smaller impulse "
                         "(the monotonicity check) fell.")
        lines.append("")
        png = plot_envelope(doc, support, out / f"envelope_{support}.png")
        if png is not None:
            lines += [f"![envelope {support}]({png.name})", ""]
    return lines


def _results_section(rows: list[dict]) -> list[str]:
    lines = ["## Episodes", "", f"{len(rows)} episodes in results.parquet.", ""]
    commits = sorted({r.get("git_commit") or "?" for r in rows})
    lines.append(f"git commit(s): {', '.join(c[:12] for c in commits)}; "
                 f"hidyn {rows[0].get('version_hidyn')}, pin {rows[0].get('version_pin')}, "
                 f"mujoco {rows[0].get('version_mujoco')}.")
    lines += ["", ("| sweep | controller | support | episodes | fell | survived | "
                   "mean max CoM dev. [m] | solve median [ms] | solve p99 [ms] | solve max [ms] |"),
              "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["sweep"], r.get("controller_label") or r["controller"], r["support"])].append(r)
    for (sweep, label, support), rs in sorted(groups.items()):
        ok = [r for r in rs if not r.get("error")]
        fell = sum(bool(r["fell"]) for r in ok)
        # back at rest for the hold after the push (rows from before the judgement: "–")
        judged = [r for r in ok if r.get("survived") is not None]
        alive = str(sum(bool(r["survived"]) for r in judged)) if judged else "–"
        dev = [r["max_com_deviation_m"] for r in ok if r.get("max_com_deviation_m") is not None]

        def stat(key, fn, ok=ok):
            xs = [r[key] for r in ok if r.get(key) is not None]
            return f"{fn(xs):.3f}" if xs else "–"

        lines.append(f"| {sweep} | {label} | {support} | {len(rs)} | {fell} | {alive} | "
                     f"{np.mean(dev) if dev else float('nan'):.4f} | "
                     f"{stat('solve_ms_median', np.median)} | {stat('solve_ms_p99', np.median)} | "
                     f"{stat('solve_ms_max', np.max)} |")
    errors = [r for r in rows if r.get("error")]
    if errors:
        lines += ["", f"{len(errors)} episodes ended in an error, e.g. `{errors[0]['error']}`."]
    lines.append("")
    return lines


def _fig3_section(doc: dict, out: Path) -> list[str]:
    lines = ["## Fig. 3: solve time, reduced vs full formulation", "",
             ("Table I stepping motion on sarcos-full; both formulations re-solve the driving "
              "(reduced) controller's problem on the same estimated states every tick, neither "
              "applied. Cascade solve time in thread CPU time and in wall-clock time."), "",
             "| | median [ms] | p99 [ms] | max [ms] |", "|---|---:|---:|---:|"]
    for key, name in (("reduced_cpu_ms", "reduced, solve CPU"), ("full_cpu_ms", "full, solve CPU"),
                      ("reduced_solve_ms", "reduced, solve wall"),
                      ("full_solve_ms", "full, solve wall")):
        r = doc[key]
        lines.append(f"| {name} | {r['median']:.3f} | {r['p99']:.3f} | {r['max']:.3f} |")
    for prefix, name in (("cpu_ratio", "full / reduced, CPU"), ("ratio", "full / reduced, wall")):
        lines.append(f"| {name} | {doc[prefix + '_full_over_reduced_median']:.2f} | "
                     f"{doc[prefix + '_full_over_reduced_p99']:.2f} | "
                     f"{doc[prefix + '_full_over_reduced_max']:.2f} |")
    lines += ["", (f"Variables: {json.dumps(doc.get('variables', {}))}. Paper: max 5 ms / "
                   "3 ms (about 40 % less with the reduction)."), ""]
    phases = doc.get("phases_cpu_ms", {})
    if phases:
        lines += [("| phase (solve CPU) | ticks | reduced median / max [ms] | "
                   "full median / max [ms] | ratio median / max |"), "|---|---:|---:|---:|---:|"]
        for phase, p in phases.items():
            lines.append(f"| {phase} | {p['ticks']} | {p['reduced']['median']:.3f} / "
                         f"{p['reduced']['max']:.3f} | {p['full']['median']:.3f} / "
                         f"{p['full']['max']:.3f} | {p['ratio_median']:.2f} / "
                         f"{p['ratio_max']:.2f} |")
        lines.append("")
    if doc.get("fell"):
        lines += [(f"The robot fell during this run ({doc.get('fall_reason')}); timings up to "
                   "the fall."), ""]
    if (out / "fig3.png").exists():
        lines += ["![Fig. 3](fig3.png)", ""]
    return lines


def _current_names(row: dict) -> dict:
    """``row`` with its controller under its current key and label (a study written by an
    earlier release keeps its keys, e.g. "hidyn" for the paper's PD, "tsid-like"); an unknown
    key is left as it is."""
    from hidyn.studies.sweep import controller_key, controller_label

    try:
        key = controller_key(row["controller"], warn=False)
    except (ConfigurationError, KeyError):
        return row
    row.update(controller=key, controller_label=controller_label(key))
    return row


def write_report(directory: str | Path) -> Path:
    """Write DIR/report.md from whatever results DIR holds.

    Raises:
        ConfigurationError: DIR holds none of envelope.json, results.parquet, fig3.json.
    """
    out = Path(directory)
    lines = [f"# hidyn study report: {out.name}", ""]
    found = False
    if (out / "fig3.json").exists():
        lines += _fig3_section(json.loads((out / "fig3.json").read_text()), out)
        found = True
    if (out / "envelope.json").exists():
        doc = json.loads((out / "envelope.json").read_text())
        for e in doc.get("directions", []):
            _current_names(e)
        lines += _envelope_section(doc, out)
        found = True
    if (out / "results.parquet").exists():
        from hidyn.studies.sweep import ResultStore

        rows = ResultStore(out / "results.parquet").rows()
        if rows:
            lines += _results_section([_current_names(r) for r in rows])
            found = True
    if not found:
        raise ConfigurationError(f"{out} holds no envelope.json, results.parquet or fig3.json; "
                                 "run 'hidyn sweep ...' with --out there first")
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
