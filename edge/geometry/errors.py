"""Errors of the geometry package: every one is a :class:`ValueError` naming what was wrong."""

from __future__ import annotations


class GeometryError(ValueError):
    """Bad input to a geometry function (the message says which input and why)."""


class EmptyCloudError(GeometryError):
    """The cloud has no usable (finite) points, or too few for the step asked."""


class DegenerateCloudError(GeometryError):
    """The cloud spans no plane (a single point, coincident or collinear points)."""


class CloudFormatError(GeometryError):
    """A point-cloud file could not be read (format, header or size problem)."""
