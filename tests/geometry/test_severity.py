"""Severity standards: FHWA LTPP, ASTM D6433 and agency thresholds, boundaries included."""

from __future__ import annotations

import pytest

from edge.severity import (
    UK_40_200,
    UK_40_300,
    AgencyThresholds,
    agency_flag,
    astm_equivalent_count,
    astm_severity,
    fhwa_severity,
)


@pytest.mark.parametrize(
    ("depth", "dim", "want"),
    [
        (0.010, 0.30, "low"),
        (0.0249, 0.30, "low"),
        (0.025, 0.30, "moderate"),
        (0.050, 0.30, "moderate"),
        (0.0501, 0.30, "high"),
        (0.080, 0.15, "high"),
        (0.080, 0.149, None),  # below the 150 mm minimum plan dimension: not a pothole
        (0.0, 0.5, None),
    ],
)
def test_fhwa(depth: float, dim: float, want: str | None) -> None:
    assert fhwa_severity(depth, dim) == want


@pytest.mark.parametrize(
    ("depth", "dia", "want"),
    [
        (0.020, 0.15, "L"),
        (0.020, 0.30, "L"),
        (0.020, 0.60, "M"),
        (0.040, 0.15, "L"),
        (0.040, 0.30, "M"),
        (0.040, 0.60, "H"),
        (0.060, 0.15, "M"),
        (0.060, 0.30, "M"),
        (0.060, 0.60, "H"),
        (0.025, 0.200, "L"),
        (0.0251, 0.2001, "M"),
        (0.050, 0.450, "M"),
        (0.0501, 0.4501, "H"),
        (0.010, 0.30, None),
        (0.030, 0.09, None),
        (0.020, 0.80, "M"),
        (0.030, 0.80, "H"),  # wider than 750 mm: by depth only
    ],
)
def test_astm(depth: float, dia: float, want: str | None) -> None:
    assert astm_severity(depth, dia) == want


def test_astm_equivalent_count() -> None:
    assert astm_equivalent_count(0.3, 0.6) == 1.0
    assert astm_equivalent_count(1.25, 1.2) == pytest.approx(2.5)


def test_agency() -> None:
    assert agency_flag(0.040, 0.300, UK_40_300)
    assert not agency_flag(0.039, 0.500, UK_40_300)
    assert not agency_flag(0.050, 0.250, UK_40_300)
    assert agency_flag(0.050, 0.250, UK_40_200)
    custom = AgencyThresholds("county", 0.050, 0.150)
    assert agency_flag(0.05, 0.15, custom) and not agency_flag(0.049, 0.15, custom)


def test_bad_values() -> None:
    with pytest.raises(ValueError, match="depth_max_m"):
        fhwa_severity(float("nan"), 0.3)
    with pytest.raises(ValueError, match="diameter_m"):
        astm_severity(0.03, -1.0)
    with pytest.raises(ValueError, match="min_depth_m"):
        AgencyThresholds("x", -0.01, 0.2)
