"""The predictors by name (``predictor.type``): ``make_predictor(cfg)`` builds the one ``cfg`` names, calibrated
online (``riskmpc.prediction.online``) unless ``predictor.online_calibration.enabled`` is false."""

from __future__ import annotations

from riskmpc.config import PlannerConfig
from riskmpc.prediction.base import Predictor
from riskmpc.prediction.cv import ConstantVelocityPredictor, StaticPredictor
from riskmpc.prediction.online import OnlineCalibratedPredictor, OnlineCalibration

__all__ = ["PREDICTORS", "constant_velocity", "make_predictor", "online_calibrated"]

PREDICTORS = ("cv", "none", "neural")


def make_predictor(cfg: PlannerConfig) -> Predictor:
    """The predictor named by ``cfg.predictor.type`` (the neural one imports torch: only when named), wrapped in
    the online calibration of ``cfg.predictor.online_calibration`` when it is enabled (``online_calibrated``)."""
    return online_calibrated(_base_predictor(cfg), cfg)


def online_calibrated(predictor: Predictor, cfg: PlannerConfig) -> Predictor:
    """``predictor`` calibrated online as ``cfg.predictor.online_calibration`` says (at the level 1 -
    ``risk.chance_epsilon`` of the chance constraint (30) unless it names one); unchanged when that is disabled,
    when ``predictor`` is calibrated online already, or for the static predictor ("none": no prediction)."""
    oc = cfg.predictor.online_calibration
    if not oc.enabled or isinstance(predictor, OnlineCalibratedPredictor | StaticPredictor):
        return predictor
    return OnlineCalibratedPredictor(predictor, OnlineCalibration.from_config(oc, 1.0 - cfg.risk.chance_epsilon))


def constant_velocity(cfg: PlannerConfig) -> ConstantVelocityPredictor:
    """The constant-velocity predictor (8)-(9) with the noise and history settings of ``cfg.predictor``
    (whatever its ``type``: also the fallback of a planning step whose predictor failed)."""
    pc = cfg.predictor
    return ConstantVelocityPredictor(pc.accel_noise, pc.position_noise, pc.initial_speed_std, pc.max_history)


def _base_predictor(cfg: PlannerConfig) -> Predictor:
    pc = cfg.predictor
    if pc.type == "cv":
        return constant_velocity(cfg)
    if pc.type == "none":
        return StaticPredictor(pc.position_noise)
    if pc.type == "neural":
        from riskmpc.prediction.neural.predictor import NeuralPredictor

        if pc.model is None:
            return NeuralPredictor.shipped("planner")
        return NeuralPredictor.from_checkpoint(pc.model)
    raise ValueError(f"planner.predictor.type must be 'cv', 'none' or 'neural', got {pc.type!r}")
