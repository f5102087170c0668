"""Geometry core: ERP projection, poses, camera models, resampling between projections."""
