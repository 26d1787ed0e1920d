"""Via-point analysis: marker trajectories as minimum-jerk splines through a few via points.

The paper's last result (after Wada & Kawato's via-point representation of
arm movements): the kinematic data are represented by 5th-order splines
through a few *via points*, with far fewer numbers and the same animation.

The package, by layer:

:mod:`facevis.kinematics.viapoints.model`
    the minimum-jerk quintic spline through given via points, and the
    least-squares via-point positions for data;
:mod:`facevis.kinematics.viapoints.extraction`
    the via points of a group of trajectories within a tolerance (greedy
    insertion, optional time refinement);
:mod:`facevis.kinematics.viapoints.compression`
    a whole recording compressed (joint, per marker, or in principal
    components), :class:`~facevis.kinematics.viapoints.compression.ViaPoints`
    and its reconstruction, the tolerance sweep;
:mod:`facevis.kinematics.viapoints.files`
    the via-point JSON file, written and fully validated on reading.

This ``__init__`` re-exports the public API of the four modules (the names
in ``__all__``), so ``from facevis.kinematics.viapoints import
compress_markers`` keeps working; each name is documented in the module
that defines it.
"""

from __future__ import annotations

from facevis.kinematics.viapoints.compression import (
    MAX_FRAMES,
    MAX_RATE_HZ,
    MAX_SAMPLES,
    MIN_RATE_HZ,
    MODES,
    ViaPoints,
    ViaTrack,
    compress_markers,
    principal_components,
    tolerance_sweep,
)
from facevis.kinematics.viapoints.extraction import CRITERIA, extract_via_points
from facevis.kinematics.viapoints.files import FILE_RATE_RANGE_HZ, MAX_VIA_FILE_BYTES, read_via_points, write_via_points
from facevis.kinematics.viapoints.model import ENDS, fit_via_positions, min_jerk_states, min_jerk_trajectory

__all__ = ["CRITERIA", "ENDS", "FILE_RATE_RANGE_HZ", "MAX_FRAMES", "MAX_RATE_HZ", "MAX_SAMPLES", "MAX_VIA_FILE_BYTES",
           "MIN_RATE_HZ", "MODES", "ViaPoints", "ViaTrack", "compress_markers", "extract_via_points",
           "fit_via_positions", "min_jerk_states", "min_jerk_trajectory", "principal_components", "read_via_points",
           "tolerance_sweep", "write_via_points"]
