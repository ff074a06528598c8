"""Trained checkpoints shipped with the package (``benchmark.pt``, ``planner.pt``); see README.md here
for how they were trained. Load them with ``riskmpc.prediction.neural.predictor.NeuralPredictor.shipped``."""
