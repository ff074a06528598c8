import math

import numpy as np
import pytest

from riskmpc.types import Observation, OccupancyGrid, Prediction, RangeScan, RobotState, Track


def test_nan_state_is_rejected_naming_the_field():
    with pytest.raises(ValueError, match=r"RobotState\.heading must be finite, got nan"):
        RobotState(x=0, y=0, heading=float("nan"))
    with pytest.raises(ValueError, match=r"RobotState\.v must be a real number"):
        RobotState(x=0, y=0, heading=0, v="fast")  # type: ignore[arg-type]


def test_track_validation():
    with pytest.raises(ValueError, match="at least one time stamp"):
        Track(id=1, times=[], positions=np.zeros((0, 2)))
    with pytest.raises(ValueError, match=r"Track\(id=2\)\.positions must have shape \(2, 2\)"):
        Track(id=2, times=[0, 1], positions=[[0, 0]])
    with pytest.raises(ValueError, match="strictly increasing"):
        Track(id=3, times=[0, 1, 1], positions=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="must be finite"):
        Track(id=4, times=[0, 1], positions=[[0, 0], [math.inf, 0]])
    with pytest.raises(ValueError, match="radius must be >= 0"):
        Track(id=5, times=[0], positions=[[0, 0]], radius=-1)
    one = Track(id=6, times=[0.0], positions=[[1.0, 2.0]])
    assert len(one) == 1 and one.last_position.tolist() == [1.0, 2.0]


def test_track_arrays_are_read_only():
    t = Track(id=1, times=[0.0, 0.1], positions=[[0, 0], [1, 1]])
    with pytest.raises(ValueError):
        t.positions[0, 0] = 5.0


def test_observation_validation():
    r = RobotState(0, 0, 0)
    with pytest.raises(ValueError, match="goal must be a pair"):
        Observation(time=0.0, robot=r, goal=(1.0,))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"Observation\.goal\[1\] must be finite"):
        Observation(time=0.0, robot=r, goal=(1.0, float("nan")))
    tr = Track(id=1, times=[0.0], positions=[[0, 0]])
    with pytest.raises(ValueError, match="unique ids"):
        Observation(time=0.0, robot=r, goal=(1, 1), tracks=[tr, tr])
    with pytest.raises(ValueError, match="Track objects"):
        Observation(time=0.0, robot=r, goal=(1, 1), tracks=[{"id": 1}])  # type: ignore[list-item]


def test_scan_and_grid_validation():
    with pytest.raises(ValueError, match="ranges must be >= 0"):
        RangeScan(angles=[0.0], ranges=[-1.0], max_range=5.0, pose=[0, 0, 0])
    with pytest.raises(ValueError, match=r"lie in \[0, 1\]"):
        OccupancyGrid(probabilities=np.full((2, 2), 1.5), origin=(0, 0), resolution=0.1)
    g = OccupancyGrid(probabilities=np.zeros((2, 3)), origin=(1.0, 2.0), resolution=0.5)
    xs, ys = g.cell_centers()
    np.testing.assert_allclose(xs, [1.25, 1.75, 2.25])
    np.testing.assert_allclose(ys, [2.25, 2.75])


def test_prediction_shapes():
    with pytest.raises(ValueError, match="cov must have shape"):
        Prediction(mean=np.zeros((1, 3, 2)), cov=np.zeros((1, 2, 2, 2)), ids=(1,), radii=[0.3], dt=0.1)
    with pytest.raises(ValueError, match="finite"):
        Prediction(mean=np.full((1, 1, 2), np.nan), cov=np.zeros((1, 1, 2, 2)), ids=(1,), radii=[0.3], dt=0.1)
    e = Prediction.empty(12, 0.15)
    assert e.num_obstacles == 0 and e.horizon == 12
