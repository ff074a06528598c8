"""``bench.recordings.crowd_recordings``: the simulated people of a crowd suite as recordings for training a
predictor, and ``riskmpc train --crowd``."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from riskmpc.bench.recordings import CROWD_SEED, crowd_recordings
from riskmpc.bench.suites import load_suite, make_episode

pytest.importorskip("rvo2")


def test_a_crowd_recording_is_the_episodes_people_as_the_source_moves_them():
    """Without noise, recording k is the obstacle source of episode CROWD_SEED + k stepped for the duration: one
    segment per person at the source's dt, the positions of the source at every step."""
    suite = load_suite("orca5")
    recs = crowd_recordings(suite, 2, duration=3.0, position_noise=0.0, rng=np.random.default_rng(0))
    assert [r.name for r in recs] == [f"orca5-{CROWD_SEED}", f"orca5-{CROWD_SEED + 1}"]
    for k, rec in enumerate(recs):
        source = make_episode(suite, CROWD_SEED + k).obstacles
        source.reset(np.random.default_rng(CROWD_SEED + k))
        truth = [source.positions.copy()]
        for _ in range(20):  # 3 s at 0.15 s
            source.step()
            truth.append(source.positions.copy())
        assert rec.dt == pytest.approx(0.15) and rec.source == "sim"
        assert len(rec.segments) == 5
        for seg in rec.segments:
            np.testing.assert_allclose(seg.times, 0.15 * np.arange(21), atol=1e-12)
            np.testing.assert_array_equal(seg.positions, np.array(truth)[:, seg.agent_id])


def test_crowd_recordings_add_the_noise_asked_for_and_refuse_what_is_no_crowd():
    suite = load_suite("orca5")
    clean = crowd_recordings(suite, 1, duration=30.0, position_noise=0.0, rng=np.random.default_rng(1))
    noisy = crowd_recordings(suite, 1, duration=30.0, position_noise=0.05, rng=np.random.default_rng(1))
    diff = np.concatenate([n.positions - c.positions for n, c in zip(noisy[0].segments, clean[0].segments,
                                                                      strict=True)])
    assert abs(float(diff.std()) - 0.05) < 0.005 and abs(float(diff.mean())) < 0.005
    with pytest.raises(ValueError, match="generator 'paper'"):
        crowd_recordings(load_suite("paper"), 1, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="visible"):
        crowd_recordings(load_suite("orca5-visible"), 1, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="duration"):
        crowd_recordings(suite, 1, duration=0.0, rng=np.random.default_rng(0))
    assert crowd_recordings(suite, 0, rng=np.random.default_rng(0)) == []


@pytest.mark.slow
def test_train_learns_from_crowd_suites_and_records_the_command(tmp_path: Path, capsys):
    pytest.importorskip("torch")
    from riskmpc.cli.predict import add_train_parser
    from riskmpc.prediction.neural.predictor import NeuralPredictor

    parser = argparse.ArgumentParser()
    add_train_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "crowd.pt"
    args = parser.parse_args(["train", "--crowd", "orca5", "mixed", "--crowd-episodes", "1", "--arch", "mlp",
                              "--dt", "0.15", "--obs", "6", "--pred", "4", "--epochs", "1", "--ensemble", "1",
                              "--augment", "rotate", "--out", str(out)])
    assert args.func(args) == 0
    assert "wrote" in capsys.readouterr().out
    meta = NeuralPredictor.from_checkpoint(out).metadata["training"]
    assert "--crowd orca5 mixed --crowd-episodes 1" in meta["command"]
