"""Calibration and timing tables of the Velodyne models the driver supports (VLP-16, VLP-32C, HDL-32E).

Laser order is the order of the 32 channels in a data block (VLP-16: channels 0-15 are the first firing
sequence of the block and 16-31 the second). Elevations and azimuth offsets are the manufacturer's values in
degrees, equal (to 1e-6 rad) to the calibrations that velodyne-decoder bundles; an azimuth offset is added to
the firing's azimuth (VLP-32C lasers sit +-1.4 / +-4.2 degrees around the firing azimuth). Vertical offsets are
velodyne-decoder's built-in ones (the manuals' "vertical correction" tables): the beam starts o above the
optical centre, so a return at range d of a laser at elevation e lies at horizontal distance d cos e and
height d sin e + o. Firing timings come
from the user manuals: time of channel j of block i after the packet's timestamp, in microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

ModelName = Literal["VLP-16", "VLP-32C", "HDL-32E"]
ReturnMode = Literal["strongest", "last", "dual"]

BLOCKS_PER_PACKET = 12
CHANNELS_PER_BLOCK = 32
DATA_PACKET_BYTES = 1206
POSITION_PACKET_BYTES = 512
BLOCK_FLAG = b"\xff\xee"

RETURN_MODE_BYTE: dict[ReturnMode, int] = {"strongest": 0x37, "last": 0x38, "dual": 0x39}
RETURN_MODE_OF_BYTE: dict[int, ReturnMode] = {v: k for k, v in RETURN_MODE_BYTE.items()}
PRODUCT_BYTE: dict[ModelName, int] = {"HDL-32E": 0x21, "VLP-16": 0x22, "VLP-32C": 0x28}
MODEL_OF_PRODUCT_BYTE: dict[int, ModelName] = {v: k for k, v in PRODUCT_BYTE.items()}


@dataclass(frozen=True)
class Model:
    """One sensor model: its lasers, range unit and firing timing."""

    name: ModelName
    elevation_deg: tuple[float, ...]  # per laser, in channel order
    azimuth_offset_deg: tuple[float, ...]  # per laser, added to the firing azimuth
    vertical_offset_m: tuple[float, ...]  # per laser: height of the beam's origin above the optical centre
    distance_unit_m: float  # one count of the 16-bit distance field
    sequence_us: float  # one firing sequence (all lasers once) including recharge
    laser_step_us: float  # between consecutive firings inside a sequence

    @property
    def lasers(self) -> int:
        return len(self.elevation_deg)

    @property
    def sequences_per_block(self) -> int:
        """Firing sequences in one data block (2 for VLP-16, whose 16 lasers fill half a block)."""
        return CHANNELS_PER_BLOCK // self.lasers

    def firings_per_packet(self, mode: ReturnMode) -> int:
        """Firing sequences one data packet carries (dual return puts each sequence in two blocks)."""
        blocks = BLOCKS_PER_PACKET // (2 if mode == "dual" else 1)
        return blocks * self.sequences_per_block

    def packet_period_us(self, mode: ReturnMode) -> float:
        """Device time between consecutive data packets."""
        return self.firings_per_packet(mode) * self.sequence_us

    def laser_offset_us(self) -> np.ndarray:
        """(lasers,) time of each laser's firing after the start of its sequence."""
        idx = np.arange(self.lasers)
        if self.name == "VLP-32C":
            idx = idx // 2  # lasers fire in pairs
        return idx * self.laser_step_us

    def ring_of_laser(self) -> np.ndarray:
        """(lasers,) ring index of each laser: 0 is the lowest elevation."""
        order = np.argsort(np.asarray(self.elevation_deg), kind="stable")
        ring = np.empty(self.lasers, dtype=np.uint8)
        ring[order] = np.arange(self.lasers, dtype=np.uint8)
        return ring


VLP16 = Model(
    name="VLP-16",
    elevation_deg=(-15.0, 1.0, -13.0, 3.0, -11.0, 5.0, -9.0, 7.0, -7.0, 9.0, -5.0, 11.0, -3.0, 13.0, -1.0, 15.0),
    azimuth_offset_deg=(0.0,) * 16,
    vertical_offset_m=(
        0.0112298,
        -0.0007315,
        0.0096757,
        -0.0021964,
        0.0081465,
        -0.0036666,
        0.0066379,
        -0.0051459,
        0.0051459,
        -0.0066379,
        0.0036666,
        -0.0081465,
        0.0021964,
        -0.0096757,
        0.0007315,
        -0.0112298,
    ),
    distance_unit_m=0.002,
    sequence_us=55.296,
    laser_step_us=2.304,
)

HDL32E = Model(
    name="HDL-32E",
    elevation_deg=(
        -30.67,
        -9.33,
        -29.33,
        -8.00,
        -28.00,
        -6.67,
        -26.67,
        -5.33,
        -25.33,
        -4.00,
        -24.00,
        -2.67,
        -22.67,
        -1.33,
        -21.33,
        0.00,
        -20.00,
        1.33,
        -18.67,
        2.67,
        -17.33,
        4.00,
        -16.00,
        5.33,
        -14.67,
        6.67,
        -13.33,
        8.00,
        -12.00,
        9.33,
        -10.67,
        10.67,
    ),
    azimuth_offset_deg=(0.0,) * 32,
    vertical_offset_m=(
        0.01717,
        0.00476,
        0.01627,
        0.00407,
        0.0154,
        0.00338,
        0.01454,
        0.0027,
        0.01371,
        0.00202,
        0.01289,
        0.00135,
        0.01209,
        0.00067,
        0.01131,
        0.0,
        0.01054,
        -0.00067,
        0.00978,
        -0.00135,
        0.00904,
        -0.00202,
        0.0083,
        -0.0027,
        0.00758,
        -0.00338,
        0.00686,
        -0.00407,
        0.00615,
        -0.00476,
        0.00545,
        -0.00545,
    ),
    distance_unit_m=0.002,
    sequence_us=46.080,
    laser_step_us=1.152,
)

VLP32C = Model(
    name="VLP-32C",
    elevation_deg=(
        -25.0,
        -1.0,
        -1.667,
        -15.639,
        -11.31,
        0.0,
        -0.667,
        -8.843,
        -7.254,
        0.333,
        -0.333,
        -6.148,
        -5.333,
        1.333,
        0.667,
        -4.0,
        -4.667,
        1.667,
        1.0,
        -3.667,
        -3.333,
        3.333,
        2.333,
        -2.667,
        -3.0,
        7.0,
        4.667,
        -2.333,
        -2.0,
        15.0,
        10.333,
        -1.333,
    ),
    azimuth_offset_deg=(
        1.4,
        -4.2,
        1.4,
        -1.4,
        1.4,
        -1.4,
        4.2,
        -1.4,
        1.4,
        -4.2,
        1.4,
        -1.4,
        4.2,
        -1.4,
        4.2,
        -1.4,
        1.4,
        -4.2,
        1.4,
        -4.2,
        4.2,
        -1.4,
        1.4,
        -1.4,
        1.4,
        -1.4,
        1.4,
        -4.2,
        4.2,
        -1.4,
        1.4,
        -1.4,
    ),
    vertical_offset_m=(
        0.0197714,
        0.0007401,
        0.0012340,
        0.0118694,
        0.0084801,
        0.0,
        0.0004936,
        0.0065965,
        0.0053970,
        -0.0002464,
        0.0002464,
        0.0045672,
        0.0039580,
        -0.0009866,
        -0.0004936,
        0.0029649,
        0.0034613,
        -0.0012340,
        -0.0007401,
        0.0027174,
        0.0024693,
        -0.0024693,
        -0.0017274,
        0.0019751,
        0.0022221,
        -0.0052061,
        -0.0034613,
        0.0017274,
        0.0014806,
        -0.0113610,
        -0.0077306,
        0.0009866,
    ),
    distance_unit_m=0.004,
    sequence_us=55.296,
    laser_step_us=2.304,
)

MODELS: dict[ModelName, Model] = {m.name: m for m in (VLP16, HDL32E, VLP32C)}


def model(name: str) -> Model:
    """The model called ``name`` (ValueError naming the known ones otherwise)."""
    try:
        return MODELS[name]  # type: ignore[index]
    except KeyError:
        raise ValueError(f"unknown Velodyne model {name!r} (known: {', '.join(MODELS)})") from None
