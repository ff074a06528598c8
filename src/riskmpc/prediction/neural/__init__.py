"""Neural obstacle-motion prediction, eq. (10)-(14): models, losses, training, calibration, checkpoints
and the ``NeuralPredictor`` that the planner uses."""
