"""Physics baselines and the predictor registry: unit tests and parity with the devkit's formulas."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cattraj.batch import FUT_STEPS, HIST_STEPS, Batch, local_to_global
from cattraj.errors import CattrajError
from cattraj.predictors.base import Predictor, load_predictor, predictor_names, register_predictor
from cattraj.predictors.physics import (ORACLE_MODELS, ConstantVelocityHeading, PhysicsOracle,
                                        physics_trajectories)


def make_batch(kin: np.ndarray, future: np.ndarray | None = None, future_mask: np.ndarray | None = None,
               dtype: torch.dtype = torch.float64) -> Batch:
    """A Batch with only what the physics baselines read: t0 kinematics and the future."""
    b = kin.shape[0]
    hist = torch.zeros((b, HIST_STEPS, 5), dtype=dtype)
    hist[:, -1, 2:5] = torch.as_tensor(kin, dtype=dtype)
    fut = torch.zeros((b, FUT_STEPS, 2), dtype=dtype) if future is None else torch.as_tensor(future, dtype=dtype)
    mask = torch.ones((b, FUT_STEPS), dtype=torch.bool) if future_mask is None else torch.as_tensor(future_mask)
    return Batch(target_hist=hist, target_hist_mask=torch.ones((b, HIST_STEPS), dtype=torch.bool),
                 target_class=torch.zeros(b, dtype=torch.int64), target_size=torch.ones((b, 2)),
                 nbr_hist=torch.zeros((b, 0, HIST_STEPS, 5)), nbr_hist_mask=torch.zeros((b, 0, HIST_STEPS), dtype=torch.bool),
                 nbr_mask=torch.zeros((b, 0), dtype=torch.bool), nbr_class=torch.zeros((b, 0), dtype=torch.int64),
                 nbr_size=torch.zeros((b, 0, 2)), nbr_pos=torch.zeros((b, 0, 2)), raster=torch.zeros((b, 0)),
                 future=fut, future_mask=mask, instance_tokens=[f"i{i}" for i in range(b)],
                 sample_tokens=[f"s{i}" for i in range(b)], origin=np.zeros((b, 2)), yaw=np.zeros(b),
                 class_names=["car"] * b)


def test_cv_straight_track():
    out = ConstantVelocityHeading().predict(make_batch(np.array([[4.0, 1.0, 0.2], [0.0, 0.0, 0.0]])))
    t = 0.5 * np.arange(1, FUT_STEPS + 1)
    assert out.trajectories.shape == (2, 1, FUT_STEPS, 2) and out.probabilities.tolist() == [[1.0], [1.0]]
    np.testing.assert_allclose(out.trajectories[0, 0, :, 0].numpy(), 4.0 * t)
    assert out.trajectories[:, :, :, 1].abs().max() == 0 and out.trajectories[1].abs().max() == 0


def test_sub_models_equal_devkit_formulas_in_global_frame():
    physics = pytest.importorskip("nuscenes.prediction.models.physics")
    devkit_funs = [physics._constant_acceleration_and_heading, physics._constant_magnitude_accel_and_yaw_rate,
                   physics._constant_speed_and_yaw_rate, physics._constant_velocity_heading_from_kinematics]
    rng = np.random.default_rng(11)
    b = 50
    kin = np.stack([rng.uniform(0, 20, b), rng.normal(0, 2, b), rng.normal(0, 0.5, b)], axis=1)
    origin, yaw = rng.uniform(200, 2000, (b, 2)), rng.uniform(-np.pi, np.pi, b)
    ours = local_to_global(physics_trajectories(kin), origin, yaw)  # (B, 4, T, 2)
    for n in range(b):
        v, a, w = kin[n]
        hx, hy = np.cos(yaw[n]), np.sin(yaw[n])
        kd = (origin[n, 0], origin[n, 1], v * hx, v * hy, a * hx, a * hy, v, w, a, yaw[n])
        for m, fun in enumerate(devkit_funs):
            np.testing.assert_allclose(ours[n, m], fun(kd, 6, 2), rtol=0, atol=1e-9)


def test_oracle_picks_the_closest_model_over_valid_steps():
    kin = np.array([[8.0, 1.5, 0.3]] * 5 + [[5.0, 0.0, 0.0]])
    cands = physics_trajectories(kin)
    future = np.stack([cands[m, m] + 0.01 for m in range(4)] + [cands[4, 2], cands[5, 0]])
    mask = np.ones((6, FUT_STEPS), dtype=bool)
    # Row 4: constant speed and yaw rate for the first 2 (valid) steps, then constant velocity on the
    # masked steps: only the valid steps may count, so the oracle must pick index 2, not 3.
    # Row 5: no future at all -> constant velocity.
    mask[4, 2:] = False
    future[4, 2:] = cands[4, 3, 2:]
    mask[5] = False
    out = PhysicsOracle().predict(make_batch(kin, future, mask)).trajectories[:, 0].numpy()
    for m in range(4):
        np.testing.assert_allclose(out[m], cands[m, m], atol=1e-12)
    np.testing.assert_allclose(out[4], cands[4, 2], atol=1e-12)
    np.testing.assert_allclose(out[5], cands[5, ORACLE_MODELS.index("constant_velocity_and_heading")])


def test_output_dtype_follows_batch_and_device():
    kin = np.array([[3.0, 0.0, 0.0]])
    assert ConstantVelocityHeading().predict(make_batch(kin, dtype=torch.float32)).trajectories.dtype == torch.float32
    out = PhysicsOracle("cpu").predict(make_batch(kin))
    assert out.trajectories.dtype == torch.float64 and out.trajectories.device.type == "cpu"
    assert out.logits is None and out.attention_distance is None


def test_registry():
    assert set(predictor_names()) >= {"cv", "oracle"}
    cv = load_predictor("cv")
    assert isinstance(cv, Predictor) and cv.name == "cv" and isinstance(load_predictor("oracle"), PhysicsOracle)
    with pytest.raises(CattrajError, match="checkpoint loading not implemented yet"):
        load_predictor("runs/model.pt")
    with pytest.raises(CattrajError, match="unknown predictor 'nope'"):
        load_predictor("nope")
    with pytest.raises(ValueError, match="already registered"):
        register_predictor("cv", lambda device: ConstantVelocityHeading(device))
