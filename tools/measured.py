"""Write the README's "Measured" section from an eval JSON (`pothole eval --drives ... --json`) and a bench JSON
(`pothole bench --json`), at the commit they describe (`git rev-parse --short HEAD`).

    python -m tools.measured --eval eval.json --bench bench.json [--readme README.md] [--plots docs/measured]

The section (from its "## Measured" heading to the next "## " heading) is replaced, or inserted before
"## Status" when absent; the rest of the README is left byte for byte. Every number in it comes from the two
files; nothing is typed by hand. Exit 2 with a message naming the file when an input cannot be used.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

from tools.sim.truth import GOAL_DEPTH_M, GOAL_DIAMETER_M

log = logging.getLogger("tools.measured")

ROOT = Path(__file__).resolve().parents[1]
HEADING = "## Measured"
PIPELINE_NAMES = {"fusion": "fusion (LiDAR)", "mono": "mono (camera only)", "both": "both (the tracker's queue)"}
WITH_DETECTOR = {"fusion": "fusion (LiDAR + detector boxes)", "mono": "mono (camera, detector boxes)"}
SIZE_ORDER = ("small", "medium", "large")
FULL_SET_PER_SPEED = 100  # the brief's accuracy targets are over >= 100 potholes per speed
PLOTS = (
    ("depth_found_vs_true.png", "found against true depth"),
    ("volume_found_vs_true.png", "found against true volume"),
    ("error_vs_speed.png", "recall and errors against speed"),
    ("error_vs_size.png", "errors against pothole size"),
)


class InputError(ValueError):
    """An eval or bench file that cannot be used (names the file and what is wrong)."""


def git_commit(root: Path = ROOT) -> str | None:
    """The short hash of HEAD, or None outside a git checkout."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() or None


def git_dirty(root: Path = ROOT) -> bool:
    """Whether tracked files other than the README and the plots differ from HEAD."""
    try:
        out = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":!README.md", ":!docs/measured"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return out.returncode == 0 and bool(out.stdout.strip())


def _num(v: Any, fmt: str = "{:.3f}", suffix: str = "") -> str:
    if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(float(v)):
        return "–"
    return fmt.format(v) + suffix


def _frac_ci(v: Any, ci: Any) -> str:
    if not isinstance(v, int | float):
        return "–"
    if isinstance(ci, list) and len(ci) == 2:
        return f"{v:.3f} ({ci[0]:.2f}-{ci[1]:.2f})"
    return f"{v:.3f}"


def _rho_ci(v: Any, ci: Any) -> str:
    if not isinstance(v, int | float):
        return "–"
    if isinstance(ci, list | tuple) and len(ci) == 2:
        return f"{v:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"
    return f"{v:.2f}"


def _pct_of(v: Any) -> str:
    return _num(v * 100 if isinstance(v, int | float) else None, "{:.1f}", " %")


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def pipeline_name(ev: dict[str, Any], p: str) -> str:
    """The pipeline's label as it ran: with detector boxes only when the evaluation's config enabled them."""
    if ev.get("detector") and p in WITH_DETECTOR:
        return WITH_DETECTOR[p]
    return PIPELINE_NAMES.get(p, p)


def _ordered(d: dict[str, Any]) -> list[tuple[str, Any]]:
    """Pipelines in the order fusion, mono, both, then any other."""
    order = list(PIPELINE_NAMES)
    return sorted(d.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else len(order))


def _figures_row(label: str, speed: str, fig: dict[str, Any] | None) -> list[str]:
    if fig is None:
        return [label, speed, "not run (service absent or nothing found)", *["–"] * 12]
    return [
        label,
        speed,
        str(fig.get("truth", "–")),
        _frac_ci(fig.get("recall"), fig.get("recall_ci")),
        _frac_ci(fig.get("precision"), fig.get("precision_ci")),
        f"{_num(fig.get('depth_err_mm_mean'), '{:.1f}', ' mm')} / "
        f"{_num(fig.get('depth_err_pct_mean'), '{:.1f}', ' %')}",
        _num(fig.get("volume_err_pct_mean"), "{:.1f}", " %"),
        _num(fig.get("area_err_pct_mean"), "{:.1f}", " %"),
        _num(fig.get("iou_mean")),
        _num(fig.get("shape_iou_mean")),
        _pct_of(fig.get("severity_fhwa_agreement")),
        _num(fig.get("position_err_m_mean"), "{:.2f}", " m"),
        str(fig.get("duplicates", "–")),
        str(fig.get("false_positives", "–")),
        _rho_ci(fig.get("score_depth_spearman"), fig.get("score_depth_spearman_ci")),
    ]


def accuracy_table(ev: dict[str, Any]) -> list[str]:
    header = [
        "pipeline",
        "mph",
        "potholes",
        "recall (95 % CI)",
        "precision (95 % CI)",
        "depth error",
        "volume error",
        "area error",
        "IoU",
        "shape IoU",
        "FHWA agreement",
        "position error",
        "duplicates",
        "false positives",
        "score-depth Spearman",
    ]
    rows: list[list[str]] = []
    by_speed = ev.get("by_speed") or {}
    for p, fig in _ordered(ev.get("pipelines") or {}):
        label = pipeline_name(ev, p)
        for s in ev.get("speeds_mph") or []:
            key = f"{float(s):g}"
            if fig is not None and key in by_speed and p in by_speed[key]:
                rows.append(_figures_row(label, key, by_speed[key][p]))
        rows.append(_figures_row(f"**{label}**", "all", fig))
    return _table(header, rows)


def size_table(ev: dict[str, Any]) -> list[str]:
    header = ["pipeline", "size class", "potholes", "recall (95 % CI)", "depth error", "volume error", "FHWA agreement"]
    rows: list[list[str]] = []
    for p, classes in _ordered(ev.get("by_size") or {}):
        for name in SIZE_ORDER:
            c = classes.get(name)
            if not c:
                continue
            rows.append(
                [
                    pipeline_name(ev, p),
                    name,
                    str(c.get("truth", "–")),
                    _frac_ci(c.get("recall"), c.get("recall_ci")),
                    f"{_num(c.get('depth_err_mm_mean'), '{:.1f}', ' mm')} / "
                    f"{_num(c.get('depth_err_pct_mean'), '{:.1f}', ' %')}",
                    _num(c.get("volume_err_pct_mean"), "{:.1f}", " %"),
                    _pct_of(c.get("severity_fhwa_agreement")),
                ]
            )
    return _table(header, rows)


def placed_table(ev: dict[str, Any]) -> list[str]:
    """Each pipeline's own final observations placed by the drive's true pose (no GNSS error, no tracker) beside
    the same pipeline's records as placed by GNSS: the difference is the placement's share."""
    placed = ev.get("placed_by_truth") or {}
    if not placed:
        return []
    header = [
        "pipeline",
        "placed by",
        "recall (95 % CI)",
        "precision (95 % CI)",
        "false positives",
        "position error",
        "shape IoU",
    ]
    rows: list[list[str]] = []
    for p, fig in _ordered(placed):
        for by, f in (("the true pose", fig), ("GNSS, through the tracker", _fig(ev, p))):
            rows.append(
                [
                    pipeline_name(ev, p),
                    by,
                    _frac_ci(f.get("recall"), f.get("recall_ci")),
                    _frac_ci(f.get("precision"), f.get("precision_ci")),
                    str(f.get("false_positives", "–")),
                    _num(f.get("position_err_m_mean"), "{:.2f}", " m"),
                    _num(f.get("shape_iou_mean")),
                ]
            )
    return _table(header, rows)


def goal_table(ev: dict[str, Any]) -> list[str]:
    """The brief's goal class scored against the brief's goals (`by_goal_class` of the eval), dry and
    water-filled apart."""
    header = [
        "pipeline",
        "potholes",
        "recall (95 % CI)",
        "depth error",
        "depth within 5 mm or 10 %",
        "volume error",
        "FHWA agreement (95 % CI)",
    ]
    rows: list[list[str]] = []
    for p, groups in _ordered(ev.get("by_goal_class") or {}):
        for name, g in groups.items():
            if not g or not g.get("truth"):
                continue
            rows.append(
                [
                    f"{pipeline_name(ev, p)}: {name}",
                    str(g["truth"]),
                    _frac_ci(g.get("recall"), g.get("recall_ci")),
                    f"{_num(g.get('depth_err_mm_mean'), '{:.1f}', ' mm')} / "
                    f"{_num(g.get('depth_err_pct_mean'), '{:.1f}', ' %')}",
                    _pct_of(g.get("depth_within_goal")),
                    _num(g.get("volume_err_pct_mean"), "{:.1f}", " %"),
                    _frac_ci(g.get("severity_fhwa_agreement"), g.get("severity_fhwa_agreement_ci")),
                ]
            )
    return _table(header, rows)


def _bench(bench: dict[str, Any], name: str) -> dict[str, Any] | None:
    for r in bench.get("benchmarks", []):
        if r.get("name") == name and "error" not in r:
            return dict(r)
    return None


def _fig(ev: dict[str, Any], pipeline: str) -> dict[str, Any]:
    return (ev.get("pipelines") or {}).get(pipeline) or {}


def published_table(ev: dict[str, Any], bench: dict[str, Any]) -> list[str]:
    """The three methods' published figures beside what this project measures of its pipeline for each."""
    fusion, mono, both = _fig(ev, "fusion"), _fig(ev, "mono"), _fig(ev, "both")

    def n(fig: dict[str, Any]) -> str:
        return f"{fig.get('matched', 0)} of {fig.get('truth', 0)} potholes matched" if fig else "not run"

    pan = (
        f"fusion: shape IoU {_num(fusion.get('shape_iou_mean'))} (placed by GNSS: "
        f"{_num(fusion.get('iou_mean'))}), volume error "
        f"{_num(fusion.get('volume_err_pct_mean'), '{:.1f}', ' %')} ({n(fusion)})"
    )
    talha = "; ".join(
        f"{p}: depth error {_num(f.get('depth_err_pct_mean'), '{:.1f}', ' %')}, FHWA agreement "
        f"{_pct_of(f.get('severity_fhwa_agreement'))} ({n(f)})"
        for p, f in (("fusion", fusion), ("both", both))
    )
    frame = _bench(bench, "mono.service_frame")
    per_frame = (
        f"{_num(frame['measured']['median'] * 1e3, '{:.1f}', ' ms')} a frame median, p95 "
        f"{_num(frame['measured']['p95'] * 1e3, '{:.1f}', ' ms')} on CPU (`mono.service_frame`)"
        if frame and frame.get("unit") == "s"
        else "`mono.service_frame` not measured"
    )
    suresh = (
        f"mono: {per_frame}; FHWA agreement {_pct_of(mono.get('severity_fhwa_agreement'))}, score-depth "
        f"Spearman {_rho_ci(mono.get('score_depth_spearman'), mono.get('score_depth_spearman_ci'))} "
        f"({n(mono)})"
    )
    rows = [
        ["Pan et al. 2024, 3D-profile segmentation", "mean IoU 0.843, mean volume error 4.26 % (6 potholes)", pan],
        [
            "Talha et al. 2023, LiDAR-camera fusion",
            "depth error < 20 %, severity 100 % (16 potholes, 30-50 mph)",
            talha,
        ],
        ["Suresh Kumar et al., monocular wireframe severity", "24 ms a frame on a GPU (RTX 3060), 42-48 FPS", suresh],
    ]
    return _table(["method", "published (their data)", "measured here (simulated drives, all speeds)"], rows)


def _fmt_value(v: Any, unit: str) -> str:
    if not isinstance(v, int | float):
        return "–"
    if unit == "s":
        return f"{v * 1e3:.3g} ms" if v < 1 else f"{v:.3g} s"
    return f"{v:,.0f} {unit}" if abs(v) >= 1000 else f"{v:.4g} {unit}"


def bench_table(bench: dict[str, Any]) -> list[str]:
    rows: list[list[str]] = []
    for r in bench.get("benchmarks", []):
        if "error" in r:
            rows.append([f"`{r['name']}`", "failed", "–", "–", "–", str(r["error"]).replace("|", "/")[:120]])
            continue
        unit = str(r.get("unit", "s"))
        m, b = r["measured"], r["baseline"]
        rows.append(
            [
                f"`{r['name']}`",
                _fmt_value(m["median"], unit),
                _fmt_value(m["p95"], unit),
                _fmt_value(b["median"], unit),
                _num(r.get("ratio"), "{:.3g}"),
                str(r.get("baseline_name", "")).replace("|", "/"),
            ]
        )
    return _table(["benchmark", "median", "p95", "baseline median", "ratio", "baseline is"], rows)


def cpu_table(bench: dict[str, Any]) -> list[str]:
    r = _bench(bench, "system.cpu_drive")
    if r is None:
        return ["`system.cpu_drive` did not run (see the performance table)."]
    f = r["figures"]
    cores = int(f.get("cores", 1))
    rows: list[list[str]] = []
    procs: dict[str, Any] = f.get("processes", {})
    for name, row in sorted(procs.items(), key=lambda kv: (not kv[1].get("in_system"), kv[0])):
        label = name if row.get("in_system") else f"{name} (not the system)"
        rows.append([label, _num(row.get("drive_pct"), "{:.1f}", " %"), _num(row.get("idle_pct"), "{:.1f}", " %")])
    rows.append(
        [
            "**system total**",
            _num(f.get("system_drive_pct"), "{:.1f}", " %"),
            _num(f.get("system_idle_pct"), "{:.1f}", " %"),
        ]
    )
    rows.append(
        [
            f"**against {cores} cores**",
            _num(f.get("system_drive_pct_of_all_cores"), "{:.1f}", " %"),
            _num(
                f.get("system_idle_pct") / cores if isinstance(f.get("system_idle_pct"), int | float) else None,
                "{:.1f}",
                " %",
            ),
        ]
    )
    d = f.get("drive", {})
    head = (
        f"A {d.get('length_m', '?')} m drive at {d.get('speed_mph', '?')} mph ({f.get('drive_s', '?')} s, sensors "
        f"{', '.join(d.get('sensors', []))}), 1 s windows: median {_num(r['measured']['median'], '{:.1f}', ' %')},"
        f" p95 {_num(r['measured']['p95'], '{:.1f}', ' %')} of one core; idle ({f.get('idle_s', '?')} s) median "
        f"{_num(r['baseline']['median'], '{:.1f}', ' %')}."
    )
    return [head, "", *_table(["process", "driving (% of one core)", "idle (% of one core)"], rows)]


REALTIME_BENCHES = ("system.cpu_drive", "system.cpu_drive_1cpu")


def _counts(row: Any) -> str:
    """A process's final counters: received / processed / dropped / shed / published and the unit."""
    if not isinstance(row, dict):
        return "not reported"
    n = [_num(row.get(k), "{:.0f}") for k in ("received", "processed", "dropped", "shed", "published")]
    return " / ".join(n) + f" {row.get('unit', '')}".rstrip()


def _sweeps(summary: Any) -> str:
    if not isinstance(summary, dict) or not isinstance(summary.get("sweeps_dropped"), int):
        return "not reported"
    return f"{summary['sweeps_dropped']} of {summary.get('sweeps_published')}"


def _frames(summary: Any) -> str:
    if not isinstance(summary, dict) or not isinstance(summary.get("frames_processed"), int):
        return "not reported"
    return f"{summary['frames_processed']} of {summary.get('frames_received')}" + (
        f" (shed {summary['frames_shed']})" if isinstance(summary.get("frames_shed"), int) else ""
    )


def _eval_realtime(ev: dict[str, Any]) -> list[str]:
    """One sentence on how the evaluation's own drives kept up (its `realtime_summary`), when it has one."""
    rs = ev.get("realtime_summary")
    if not isinstance(rs, dict):
        return []
    on = f"{rs.get('cpus')} CPU" + ("" if rs.get("cpus") == 1 else "s") + (" (`--cpus`)" if rs.get("confined") else "")
    if rs.get("hog"):
        on += " beside a CPU hog (`--hog`)"
    lag = rs.get("lag_max_s")
    return [
        f"The evaluation's drives above (the vehicle on {on}): sweeps dropped {_sweeps(rs)}, frames processed by "
        f"mono {_frames(rs)}, worst lag of any process {_num(lag, '{:.2f}', ' s')}.",
        "",
    ]


def realtime_table(bench: dict[str, Any], ev: dict[str, Any]) -> list[str]:
    """Per process: its CPU and how it kept up (its final counters) on the same drive with the vehicle on all
    the machine's CPUs and confined to one (`system.cpu_drive`, `system.cpu_drive_1cpu`); then sweeps dropped
    and the mono service's frames processed, and the evaluation's own drives."""
    runs = [_bench(bench, name) for name in REALTIME_BENCHES]
    if all(r is None for r in runs):
        return [f"`{REALTIME_BENCHES[0]}` and `{REALTIME_BENCHES[1]}` did not run (see the performance table).", ""]
    figs: list[dict[str, Any]] = [(r or {}).get("figures", {}) for r in runs]
    n = figs[0].get("vehicle_cpus", figs[0].get("cores", "all"))
    cols = [f"{n} CPUs", "1 CPU"]
    names: set[str] = set()
    for f in figs:
        names |= set(f.get("processes", {})) | set(f.get("realtime", {}))

    def in_system(name: str) -> bool:
        return name.startswith(("driver-", "service-"))

    rows: list[list[str]] = []
    for name in sorted(names, key=lambda x: (not in_system(x), x)):
        cpu = [_num(f.get("processes", {}).get(name, {}).get("drive_pct"), "{:.1f}", " %") for f in figs]
        if not in_system(name):
            rows.append([f"{name} (not the system)", *cpu, "–", "–", "–"])
            continue
        rt = [f.get("realtime", {}).get(name) if f else None for f in figs]
        lag = " / ".join(_num((r or {}).get("lag_max_s"), "{:.2f}", " s") for r in rt)
        rows.append([name, *cpu, *[_counts(r) if f else "–" for r, f in zip(rt, figs, strict=True)], lag])
    rows.append(["**system total**", *[_num(f.get("system_drive_pct"), "{:.1f}", " %") for f in figs], "", "", ""])
    summaries = [f.get("realtime_summary") if f else None for f in figs]
    rows.append(["**sweeps dropped**", "", "", *[_sweeps(x) for x in summaries], ""])
    rows.append(["**frames processed (mono)**", "", "", *[_frames(x) for x in summaries], ""])
    header = [
        "process",
        f"CPU, {cols[0]} (% of one core)",
        f"CPU, {cols[1]}",
        f"received / processed / dropped / shed / published, {cols[0]}",
        f"the same, {cols[1]}",
        f"lag max, {cols[0]} / {cols[1]}",
    ]
    d = figs[0].get("drive") or figs[1].get("drive") or {}
    head = (
        f"The same {d.get('length_m', '?')} m drive at {d.get('speed_mph', '?')} mph with the vehicle's processes "
        f"on all {n} CPUs (`{REALTIME_BENCHES[0]}`, the simulator beside them) and confined to one CPU "
        f"(`{REALTIME_BENCHES[1]}`, `pothole eval --cpus 1`: the simulator on the others). CPU is "
        "% of one core over the drive; the counts are each process's final health counters (fusion counts sweeps, "
        "mono and the detector frames; `not reported`: the process published none). A sweep is dropped when the "
        "Velodyne driver published it and fusion never processed it."
    )
    return [head, "", *_table(header, rows), "", *_eval_realtime(ev)]


def eval_command(ev: dict[str, Any]) -> str:
    speeds = ",".join(f"{float(s):g}" for s in ev.get("speeds_mph") or [])
    cmd = f"pothole eval --drives {ev.get('drives_per_speed')} --speeds {speeds}"
    if ev.get("potholes_per_drive") is not None:
        cmd += f" --potholes {ev['potholes_per_drive']}"
    if ev.get("seed"):
        cmd += f" --seed {ev['seed']}"
    pipes = list(ev.get("pipelines") or {})
    if len(pipes) == 1:
        cmd += f" --pipeline {pipes[0]}"
    rs = ev.get("realtime_summary") or {}
    if rs.get("confined"):
        cmd += f" --cpus {rs.get('cpus')}"
    if rs.get("hog"):
        cmd += " --hog"
    return cmd + " --json"


def section(
    ev: dict[str, Any],
    bench: dict[str, Any],
    commit: str | None,
    dirty: bool,
    plots_dir: str | None,
    plots_present: list[str],
    eval_path: str = "out/eval.json",
    bench_path: str = "out/bench.json",
) -> str:
    """The whole "## Measured" section (ends with a blank line)."""
    at = f"`{commit}`" if commit else "an unknown commit (not a git checkout)"
    if dirty:
        at += " with uncommitted changes"
    ran_at = [
        f"the {what} ran at `{c}`"
        for what, c in (("evaluation", ev.get("commit")), ("benchmarks", bench.get("commit")))
        if c and c != commit
    ]
    if ran_at and commit:
        at += f" ({'; '.join(ran_at)})"
    per_speed = (ev.get("drives_per_speed") or 0) * (ev.get("potholes_per_drive") or 0)
    ecmd = eval_command(ev)
    if plots_dir:
        ecmd += f" --plots {plots_dir}"
    cores = (_bench(bench, "system.cpu_drive") or {}).get("figures", {}).get("cores")
    placed = placed_table(ev)
    placed_lines = (
        [
            "The same drives' observations of each pipeline placed by the simulator's true vehicle pose "
            "instead of GNSS (`placed_by_truth`: the pipeline's process as it ran in the whole system, "
            "without the placement error and the tracker):",
            "",
            *placed,
            "",
        ]
        if placed
        else []
    )
    lines = [
        HEADING,
        "",
        f"Generated by `tools/measured.py` at commit {at}, from the two commands below"
        + (f" (this machine: {cores} cores)" if cores else "")
        + ". Simulated drives (`docs/sim.md`): accuracy "
        "is scored against the simulator's exact truth; fractions with 95 % Wilson intervals.",
        "",
        f"### Accuracy: `{ecmd}`",
        "",
        f"{ev.get('drives_per_speed')} random drive(s) per speed, {per_speed or '?'} potholes per speed; sensors "
        f"rendered: {', '.join(ev.get('rendered') or [])}. Depth error is of the maximum depth; errors are mean "
        "absolute over matched potholes."
        + (
            " **A small run: the full evaluation (`make eval`) has >= 100 potholes per speed.**"
            if per_speed < FULL_SET_PER_SPEED
            else ""
        ),
        "",
        *accuracy_table(ev),
        "",
        "Shape IoU compares the outlines with their centroids made to coincide (the outline alone); IoU as placed "
        "includes the GNSS placement error, which the simulated receiver's 0.5 m bias per axis dominates.",
        "",
        f"The brief's goal class (>= {GOAL_DIAMETER_M * 1000:.0f} mm across and >= {GOAL_DEPTH_M * 1000:.0f} mm "
        "deep), against its goals (recall >= 95 %, depth error <= 5 mm or 10 %, volume error <= 10 %, FHWA "
        "agreement >= 95 %); precision is the table's above (a found pothole outside the class is still a pothole):",
        "",
        *goal_table(ev),
        "",
        *placed_lines,
        "By size class (small < 0.3 m <= medium < 0.75 m <= large, mean plan diameter):",
        "",
        *size_table(ev),
        "",
        "### Beside the published figures of the three methods",
        "",
        *published_table(ev, bench),
        "",
        "The papers measured real potholes with their own sensors; these are this project's pipelines on "
        "simulated drives, so the comparison says how close the implementation comes, not which method is better.",
        "",
        "### Performance: `pothole bench --json`",
        "",
        "Every registered benchmark with its baseline run in the same process (ratio = measured median / baseline "
        "median).",
        "",
        *bench_table(bench),
        "",
        "### Whole-system CPU (`system.cpu_drive`)",
        "",
        *cpu_table(bench),
        "",
        f"### Real time (`{REALTIME_BENCHES[0]}`, `{REALTIME_BENCHES[1]}`)",
        "",
        *realtime_table(bench, ev),
    ]
    if plots_dir and plots_present:
        lines += [f"### Plots (`--plots {plots_dir}`)", ""]
        for name, title in PLOTS:
            if name in plots_present:
                lines += [f"![{title}]({plots_dir}/{name})", ""]
    lines += [
        "### Regenerate",
        "",
        "```sh",
        f"{ecmd} > {eval_path}",
        f"pothole bench --json > {bench_path}",
        f"python -m tools.measured --eval {eval_path} --bench {bench_path} --readme README.md"
        + (f" --plots {plots_dir}" if plots_dir else ""),
        "```",
        "",
        "`make eval` runs all three on the full set (9 drives of 12 potholes per speed at 30, 40 and 50 mph).",
        "",
    ]
    return "\n".join(lines) + "\n"


def replace_section(readme: str, new: str) -> str:
    """``readme`` with its "## Measured" section replaced by ``new`` (or inserted before "## Status", or
    appended); every other byte kept."""
    lines = readme.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines) if ln.rstrip() == HEADING), None)
    if start is None:
        at = next((i for i, ln in enumerate(lines) if ln.startswith("## Status")), None)
        if at is None:
            sep = "" if readme.endswith("\n\n") or not readme else ("\n" if readme.endswith("\n") else "\n\n")
            return readme + sep + new
        return "".join(lines[:at]) + new + "".join(lines[at:])
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    tail = "".join(lines[end:])
    return "".join(lines[:start]) + (new if tail else new.rstrip("\n") + "\n") + tail


def _load(path: str, kind: str, required: tuple[str, ...]) -> dict[str, Any]:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: cannot read the {kind} JSON: {e}") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: the {kind} JSON must be an object")
    missing = [k for k in required if k not in data]
    if missing:
        raise InputError(f"{path}: not {kind} output: missing key(s) {', '.join(missing)}")
    return data


def _shown(path: str, root: Path) -> str:
    """``path`` as the regenerate commands show it: relative to the README's folder when inside it."""
    p = Path(path).resolve()
    return str(p.relative_to(root)) if p.is_relative_to(root) else path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.measured", description=__doc__.split("\n")[0])
    ap.add_argument("--eval", required=True, help="output of `pothole eval --drives ... --json`")
    ap.add_argument("--bench", required=True, help="output of `pothole bench --json`")
    ap.add_argument("--readme", default=str(ROOT / "README.md"), help="the README to update (default: the repo's)")
    ap.add_argument("--plots", default=None, help="the plots folder, relative to the README (`eval --plots`)")
    ap.add_argument("--commit", default=None, help="the commit to name (default: git rev-parse --short HEAD)")
    ap.add_argument("--stdout", action="store_true", help="print the section instead of writing the README")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        ev = _load(args.eval, "eval", ("speeds_mph", "drives_per_speed", "rendered", "pipelines", "drives"))
        bench = _load(args.bench, "bench", ("benchmarks",))
    except InputError as e:
        log.error("%s", e)
        return 2
    readme = Path(args.readme)
    root = readme.resolve().parent
    commit = args.commit or git_commit(root)
    plots_present = sorted(p.name for p in (root / args.plots).glob("*.png")) if args.plots else []
    text = section(
        ev,
        bench,
        commit,
        False if args.commit else git_dirty(root),
        args.plots,
        plots_present,
        _shown(args.eval, root),
        _shown(args.bench, root),
    )
    if args.stdout:
        sys.stdout.write(text)
        return 0
    try:
        old = readme.read_text(encoding="utf-8")
    except OSError as e:
        log.error("%s: cannot read the README: %s", readme, e)
        return 2
    readme.write_text(replace_section(old, text), encoding="utf-8")
    log.info("%s: wrote the Measured section (commit %s)", readme, commit)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
