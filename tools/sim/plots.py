"""The evaluation's plots (PNG) from `pothole eval --drives ... --json` output: found against true depth and
volume, recall and errors against speed, errors against pothole size.

    pothole eval --drives N ... --plots DIR          (during the run)
    python -m tools.sim.plots EVAL.json DIR          (afterwards, from the JSON)

matplotlib is the optional extra ``plots`` (``pip install 'pothole-edge[plots]'``); nothing else needs it.
Input: the result's ``potholes`` rows (tools/sim/evaluate.py: one per true pothole per pipeline and drive).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from tools.sim.truth import SIZE_CLASSES

COLOURS = {"fusion": "tab:blue", "mono": "tab:orange", "both": "tab:green"}
FHWA_MM = (25.0, 50.0)
FILES = ("depth_found_vs_true.png", "volume_found_vs_true.png", "error_vs_speed.png", "error_vs_size.png")


class PlotsUnavailableError(RuntimeError):
    """matplotlib is not installed (the optional extra ``plots``)."""


def available() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlotsUnavailableError("plots need matplotlib: pip install 'pothole-edge[plots]'") from None
    return plt


def _pipelines(rows: list[dict[str, Any]]) -> list[str]:
    return sorted({str(r["pipeline"]) for r in rows}, key=lambda p: list(COLOURS).index(p) if p in COLOURS else 9)


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _scatter_found_true(
    plt: Any,
    rows: list[dict[str, Any]],
    true_key: str,
    found_key: str,
    scale: float,
    unit: str,
    title: str,
    out: Path,
    log_axes: bool,
) -> None:
    fig, ax = plt.subplots(figsize=(6, 5.5), dpi=110)
    hi = 0.0
    lo = math.inf
    for p in _pipelines(rows):
        pts = [
            (r[true_key] * scale, r[found_key] * scale)
            for r in rows
            if r["pipeline"] == p
            and r["matched"]
            and _finite(r.get(found_key))
            and _finite(r.get(true_key))
            and (not log_axes or (r[found_key] > 0 and r[true_key] > 0))
        ]
        if not pts:
            continue
        xs, ys = zip(*pts, strict=True)
        ax.scatter(xs, ys, s=14, alpha=0.7, color=COLOURS.get(p), label=f"{p} ({len(pts)})")
        hi = max(hi, *xs, *ys)
        lo = min(lo, *xs, *ys)
    if hi > 0:
        lo = lo if log_axes and math.isfinite(lo) else 0.0
        ax.plot([lo, hi], [lo, hi], color="k", lw=0.8, label="found = true")
        ax.fill_between([lo, hi], [lo * 0.9, hi * 0.9], [lo * 1.1, hi * 1.1], color="k", alpha=0.08, label="± 10 %")
    if true_key.startswith("depth"):
        for t in FHWA_MM:
            ax.axvline(t, color="grey", lw=0.6, ls=":")
            ax.axhline(t, color="grey", lw=0.6, ls=":")
    if log_axes:
        ax.set_xscale("log")
        ax.set_yscale("log")
    ax.set_xlabel(f"true {title} ({unit})")
    ax.set_ylabel(f"found {title} ({unit})")
    ax.set_title(f"found against true {title} (matched potholes)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def _median(v: list[float]) -> float:
    s = sorted(v)
    n = len(s)
    return s[n // 2] if n % 2 else (s[n // 2 - 1] + s[n // 2]) / 2


def _wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, c - h), min(1.0, c + h)


def _error_vs_speed(plt: Any, rows: list[dict[str, Any]], out: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), dpi=110)
    speeds = sorted({float(r["speed_mph"]) for r in rows})
    pipes = _pipelines(rows)
    width = 1.2
    for k, p in enumerate(pipes):
        off = (k - (len(pipes) - 1) / 2) * width
        xs, rec, lo, hi = [], [], [], []
        for s in speeds:
            sel = [r for r in rows if r["pipeline"] == p and float(r["speed_mph"]) == s]
            if not sel:
                continue
            m = sum(1 for r in sel if r["matched"])
            a, b = _wilson(m, len(sel))
            xs.append(s + off)
            rec.append(m / len(sel))
            lo.append(m / len(sel) - a)
            hi.append(b - m / len(sel))
        axes[0].errorbar(xs, rec, yerr=[lo, hi], fmt="o", capsize=3, color=COLOURS.get(p), label=p)
        for ax, key in ((axes[1], "depth_err_pct"), (axes[2], "volume_err_pct")):
            data, pos = [], []
            for s in speeds:
                v = [
                    abs(r[key])
                    for r in rows
                    if r["pipeline"] == p and float(r["speed_mph"]) == s and r["matched"] and _finite(r.get(key))
                ]
                if v:
                    data.append(v)
                    pos.append(s + off)
            if data:
                bp = ax.boxplot(
                    data,
                    positions=pos,
                    widths=width * 0.9,
                    showfliers=True,
                    patch_artist=True,
                    manage_ticks=False,
                    medianprops={"color": "k"},
                )
                for box in bp["boxes"]:
                    box.set_facecolor(COLOURS.get(p, "grey"))
                    box.set_alpha(0.5)
                ax.plot(pos, [_median(d) for d in data], color=COLOURS.get(p), lw=1, label=p)
    axes[0].set_ylim(0, 1.05)
    axes[0].set_ylabel("recall (95 % Wilson interval)")
    axes[1].set_ylabel("|depth error| (% of true max depth)")
    axes[2].set_ylabel("|volume error| (% of true volume)")
    for ax in axes[1:]:
        ax.axhline(10, color="grey", lw=0.6, ls=":", label="10 %")
        ax.set_ylim(bottom=0)
    for ax in axes:
        ax.set_xlabel("speed (mph)")
        ax.set_xticks(speeds)
    _finish(plt, fig, axes, "recall and errors against speed", out)


def _finish(plt: Any, fig: Any, axes: Any, title: str, out: Path) -> None:
    """Grid and legend on every panel, the title, then the PNG written and the figure closed."""
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def _error_vs_size(plt: Any, rows: list[dict[str, Any]], out: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), dpi=110)
    pipes = _pipelines(rows)
    for p in pipes:
        for ax, key in ((axes[0], "depth_err_pct"), (axes[1], "volume_err_pct")):
            pts = [
                (float(r["diameter_m"]), float(r[key]))
                for r in rows
                if r["pipeline"] == p and r["matched"] and _finite(r.get(key)) and _finite(r.get("diameter_m"))
            ]
            if pts:
                xs, ys = zip(*pts, strict=True)
                ax.scatter(xs, ys, s=14, alpha=0.7, color=COLOURS.get(p), label=p)
    names = [name for _, _, name in SIZE_CLASSES]
    width = 0.8 / max(len(pipes), 1)
    for k, p in enumerate(pipes):
        rec: list[float] = []
        err_lo: list[float] = []
        err_hi: list[float] = []
        bar_x: list[float] = []
        for i, name in enumerate(names):
            sel = [r for r in rows if r["pipeline"] == p and r["size_class"] == name]
            if not sel:
                continue
            m = sum(1 for r in sel if r["matched"])
            a, b = _wilson(m, len(sel))
            bar_x.append(i + (k - (len(pipes) - 1) / 2) * width)
            rec.append(m / len(sel))
            err_lo.append(m / len(sel) - a)
            err_hi.append(b - m / len(sel))
        axes[2].bar(
            bar_x, rec, width=width * 0.95, yerr=[err_lo, err_hi], capsize=3, color=COLOURS.get(p), alpha=0.8, label=p
        )
    for ax, what in ((axes[0], "depth error (% of true max depth)"), (axes[1], "volume error (% of true volume)")):
        ax.axhline(0, color="k", lw=0.8)
        for lo, _, _ in SIZE_CLASSES[1:]:
            ax.axvline(lo, color="grey", lw=0.6, ls=":")
        ax.set_xlabel("true diameter (m; size classes at 0.3 and 0.75 m)")
        ax.set_ylabel(f"signed {what}")
    axes[2].set_xticks(range(len(names)))
    axes[2].set_xticklabels(names)
    axes[2].set_ylim(0, 1.05)
    axes[2].set_ylabel("recall (95 % Wilson interval)")
    axes[2].set_xlabel("size class")
    _finish(plt, fig, axes, "errors against pothole size", out)


def write_plots(result: dict[str, Any], folder: str | Path) -> list[Path]:
    """Write the four PNGs into ``folder`` (created); returns their paths. Raises PlotsUnavailableError without
    matplotlib, ValueError when ``result`` has no ``potholes`` rows."""
    rows = result.get("potholes")
    if not isinstance(rows, list):
        raise ValueError("the eval result has no 'potholes' rows (run `pothole eval --drives ...`)")
    plt = _pyplot()
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / name for name in FILES]
    _scatter_found_true(plt, rows, "depth_true_m", "depth_found_m", 1000.0, "mm", "max depth", paths[0], False)
    _scatter_found_true(plt, rows, "volume_true_m3", "volume_found_m3", 1000.0, "L", "volume", paths[1], True)
    _error_vs_speed(plt, rows, paths[2])
    _error_vs_size(plt, rows, paths[3])
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.sim.plots", description="the evaluation's plots")
    ap.add_argument("eval_json", help="output of `pothole eval --drives ... --json`")
    ap.add_argument("folder", help="where the PNGs go")
    args = ap.parse_args(argv)
    try:
        result = json.loads(Path(args.eval_json).read_text(encoding="utf-8"))
        for p in write_plots(result, args.folder):
            print(p)
    except (OSError, json.JSONDecodeError, ValueError, PlotsUnavailableError) as e:
        print(f"{args.eval_json}: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
