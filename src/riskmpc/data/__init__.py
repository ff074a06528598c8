"""Pedestrian trajectory data: the ETH/UCY loader (with the shipped UCY recordings) and simulated
trajectories of the world's obstacle behaviours. Only training and evaluation use this package; the
planner never imports it."""

from riskmpc.data.ethucy import (
    UCY_NAMES,
    Recording,
    Samples,
    SceneTable,
    Segment,
    load_ethucy,
    load_recordings,
    load_ucy,
    make_samples,
    make_windows,
    resample,
    resolve_data_args,
    scene_table,
    ucy_files,
)

__all__ = [
    "UCY_NAMES",
    "Recording",
    "Samples",
    "SceneTable",
    "Segment",
    "load_ethucy",
    "load_recordings",
    "load_ucy",
    "make_samples",
    "make_windows",
    "resample",
    "resolve_data_args",
    "scene_table",
    "ucy_files",
]
