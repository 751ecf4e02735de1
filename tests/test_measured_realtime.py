"""tools/measured.py: the README's real-time table (per process CPU at all CPUs and at one CPU, how each kept
up, sweeps dropped, frames processed) from the bench and eval fixtures of measured_fixtures.py, which build
the counters from Health messages through tools/sim/realtime.py."""

from __future__ import annotations

from measured_fixtures import bench_result, eval_result

from tools import measured


def _rows(lines: list[str]) -> dict[str, list[str]]:
    """The table's rows by their first cell."""
    out: dict[str, list[str]] = {}
    for ln in lines:
        if ln.startswith("| ") and not ln.startswith("|---"):
            cells = [c.strip() for c in ln.strip("|").split("|")]
            out[cells[0]] = cells[1:]
    return out


def test_realtime_table_sets_both_cpu_counts_side_by_side() -> None:
    ev = eval_result(one_cpu_hog=True)
    lines = measured.realtime_table(bench_result(), ev)
    rows = _rows(lines)
    head = rows["process"]
    assert head[0] == "CPU, 2 CPUs (% of one core)" and head[1] == "CPU, 1 CPU"
    # fusion: 60.25 % at 2 CPUs, 70 % at one; it lost 3 of the 90 sweeps the driver published at one CPU
    assert rows["service-fusion"][:2] == ["60.2 %", "70.0 %"]
    assert rows["service-fusion"][2:4] == ["90 / 90 / 0 / 0 / 0 sweeps", "90 / 87 / 3 / 0 / 0 sweeps"]
    assert rows["service-fusion"][4] == "0.40 s / 3.40 s"
    assert rows["**sweeps dropped**"][2:4] == ["0 of 90", "3 of 90"]
    assert rows["**frames processed (mono)**"][2:4] == ["140 of 150 (shed 10)", "60 of 150 (shed 90)"]
    # mono has counters but no CPU sample in the fixture; the tracker reported none: shown as such, never 0
    assert rows["service-mono"][:2] == ["–", "–"]
    assert rows["service-tracker"][2:4] == ["not reported", "not reported"]
    assert rows["sim-play (not the system)"][:2] == ["4.0 %", "4.5 %"]
    assert rows["**system total**"][:2] == ["67.8 %", "79.5 %"]
    assert len({len(r) for r in rows.values()}) == 1
    # the evaluation's own drives (--cpus 1 --hog; drive k lost k sweeps of 90)
    text = "\n".join(lines)
    assert "the vehicle on 1 CPU (`--cpus`) beside a CPU hog (`--hog`)): sweeps dropped 1 of 180" in text
    assert "frames processed by mono 159 of 200 (shed 41)" in text
    assert measured.eval_command(ev).endswith(" --cpus 1 --hog --json")
    plain = "\n".join(measured.realtime_table(bench_result(), eval_result()))
    assert "(the vehicle on 2 CPUs): sweeps dropped 1 of 180" in plain
    assert "--cpus" not in measured.eval_command(eval_result())


def test_realtime_table_without_the_benchmarks_or_the_eval_summary() -> None:
    bench = bench_result()
    bench["benchmarks"] = [b for b in bench["benchmarks"] if not str(b["name"]).startswith("system.")]
    ev = eval_result()
    del ev["realtime_summary"]
    assert "did not run" in measured.realtime_table(bench, ev)[0]
    # only the one-CPU run: its columns filled, the other's shown as absent
    bench = bench_result()
    bench["benchmarks"] = [b for b in bench["benchmarks"] if b["name"] != "system.cpu_drive"]
    lines = measured.realtime_table(bench, ev)
    rows = _rows(lines)
    assert rows["service-fusion"][:4] == ["–", "70.0 %", "–", "90 / 87 / 3 / 0 / 0 sweeps"]
    assert not any(ln.startswith("The evaluation's drives") for ln in lines)


def test_the_section_carries_the_realtime_table() -> None:
    sec = measured.section(eval_result(), bench_result(), "abc1234", False, None, [])
    assert "### Real time (`system.cpu_drive`, `system.cpu_drive_1cpu`)" in sec
    assert sec.index("### Whole-system CPU") < sec.index("### Real time") < sec.index("### Regenerate")
    assert "| **sweeps dropped** |  |  | 0 of 90 | 3 of 90 |  |" in sec
