"""Obstacle-motion predictors behind one interface (``Predictor``)."""

from riskmpc.prediction.base import Predictor
from riskmpc.prediction.cv import ConstantVelocityPredictor, StaticPredictor

__all__ = ["ConstantVelocityPredictor", "Predictor", "StaticPredictor"]
