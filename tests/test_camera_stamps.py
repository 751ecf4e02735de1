"""The frame-stamp sidecar: parsing, its errors, writing, rebasing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.camera_stamps import SidecarError, SidecarWriter, read_sidecar, rebase, sidecar_path

EPOCH = 1_700_000_000_000_000_000


def test_sidecar_path_replaces_the_video_suffix() -> None:
    assert sidecar_path("/run/camera.avi") == Path("/run/camera.stamps.csv")
    assert sidecar_path("front-20250101T000000-0001.avi").name == "front-20250101T000000-0001.stamps.csv"


def test_plain_simulator_file_is_relative_device_time(tmp_path: Path) -> None:
    p = tmp_path / "camera.stamps.csv"
    p.write_text("frame,stamp_ns\n0,5000000\n1,38333333\n2,71666667\n")
    sc = read_sidecar(p)
    assert sc.time == "relative" and sc.clock == "device"
    assert sc.stamps_ns.tolist() == [5000000, 38333333, 71666667]


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("frame,stamp\n0,1\n", "expected the header"),
        ("frame,stamp_ns\n0,1\n2,5\n", ":3: frame 2 where frame 1"),
        ("frame,stamp_ns\n0,10\n1,10\n", ":3: stamp_ns 10 does not increase"),
        ("frame,stamp_ns\n0,abc\n", ":2: not integers"),
        ("frame,stamp_ns\n0,1,2\n", ":2: expected 2 fields"),
        ("# time=sideways\nframe,stamp_ns\n0,1\n", "time='sideways'"),
        ("# clock=sundial\nframe,stamp_ns\n0,1\n", "clock='sundial'"),
        ("", "no header"),
    ],
)
def test_bad_sidecars_name_file_line_and_reason(tmp_path: Path, text: str, needle: str) -> None:
    p = tmp_path / "x.stamps.csv"
    p.write_text(text)
    with pytest.raises(SidecarError) as err:
        read_sidecar(p)
    assert str(p) in str(err.value) and needle in str(err.value)


def test_missing_sidecar_is_a_sidecar_error(tmp_path: Path) -> None:
    with pytest.raises(SidecarError, match="cannot read"):
        read_sidecar(tmp_path / "none.stamps.csv")


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=10**9), min_size=1, max_size=50), st.sampled_from(["host", "gnss"]))
def test_writer_round_trips_absolute_stamps(
    tmp_path_factory: pytest.TempPathFactory, gaps: list[int], clock: str
) -> None:
    p = tmp_path_factory.mktemp("sc") / "r.stamps.csv"
    stamps = (EPOCH + np.cumsum(gaps)).tolist()
    w = SidecarWriter(p, time="absolute", clock=clock)  # type: ignore[arg-type]
    for s in stamps:
        w.write(int(s))
    w.close()
    sc = read_sidecar(p)
    assert sc.time == "absolute" and sc.clock == clock and sc.stamps_ns.tolist() == stamps


def test_writer_keeps_the_file_valid_when_the_clock_steps_back(tmp_path: Path) -> None:
    p = tmp_path / "r.stamps.csv"
    w = SidecarWriter(p)
    for s in (100, 200, 150, 300):
        w.write(s)
    w.close()
    assert read_sidecar(p).stamps_ns.tolist() == [100, 200, 201, 300]


def test_rebase_rules(tmp_path: Path) -> None:
    p = tmp_path / "a.stamps.csv"
    p.write_text("frame,stamp_ns\n0,5000000\n1,38000000\n")
    rel = read_sidecar(p)
    r = rebase(rel, EPOCH, "host", wall_now_ns=123)
    assert r.stamps_ns.tolist() == [EPOCH + 5000000, EPOCH + 38000000] and r.clock == "host"
    r = rebase(rel, None, "host", wall_now_ns=EPOCH)
    assert r.stamps_ns.tolist() == [EPOCH, EPOCH + 33000000] and r.clock == "device"
    p.write_text(f"# time=absolute clock=gnss\nframe,stamp_ns\n0,{EPOCH}\n1,{EPOCH + 10}\n")
    ab = read_sidecar(p)
    assert rebase(ab, None, "host", 0).stamps_ns.tolist() == [EPOCH, EPOCH + 10]
    assert rebase(ab, None, "host", 0).clock == "gnss"
    assert rebase(ab, 1000, "gnss", 0).stamps_ns.tolist() == [1000, 1010]
