"""Geometry core: ERP projection, poses, camera models, resampling between projections.

Modules (frames and units per docs/design.md §3, docs/conventions.md):

* :mod:`~omnibench.geometry.erp` — the one ERP ray grid (W = 2H, pixel centres at +0.5), FOV masks,
  row weights, solid angles (numpy and torch);
* :mod:`~omnibench.geometry.poses` — SE(3) helpers, ``T_a_b`` maps b -> a, Z-up world;
* :mod:`~omnibench.geometry.cameras` — calibrated camera models (OpenCV pixel convention);
* :mod:`~omnibench.geometry.resample` — camera <-> ERP, camera -> camera, ERP -> ERP, ERP -> pinhole resampling;
* :mod:`~omnibench.geometry.kalibr` — Kalibr camchain YAML reader;
* :mod:`~omnibench.geometry.splat` — the one splatting routine (points -> ERP).
"""

from omnibench.geometry.cameras import (EUCM, UCM, CameraModel, DoubleSphere, Equidistant, KannalaBrandt,
                                        Omni, Pinhole, pixel_centers_erp_to_opencv,
                                        pixel_centers_opencv_to_erp)

__all__ = ["CameraModel", "Pinhole", "Equidistant", "KannalaBrandt", "DoubleSphere", "UCM", "EUCM", "Omni",
           "pixel_centers_opencv_to_erp", "pixel_centers_erp_to_opencv"]
