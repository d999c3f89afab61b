import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gmsfm_lite.geometry import (
    axis_angle_to_rotmat, axis_angle_to_rotmat_np, camera_centers, invert_rigid, look_at_cam_from_world,
    quat_wxyz_to_rotmat, rotation_angle_deg, rotmat_to_quat_wxyz, umeyama,
)

vec3 = st.lists(st.floats(-3, 3), min_size=3, max_size=3).map(np.array)


@given(vec3)
@settings(max_examples=50, deadline=None)
def test_rotations_round_trip_through_quaternions(v):
    R = axis_angle_to_rotmat_np(v)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1)
    q = rotmat_to_quat_wxyz(R)
    assert q[0] >= 0 and np.isclose(np.linalg.norm(q), 1)
    assert np.allclose(quat_wxyz_to_rotmat(q), R, atol=1e-10)


def test_rotation_angle_and_180_degree_quaternion():
    R = axis_angle_to_rotmat_np(np.array([0, 0, np.pi]))
    assert np.isclose(rotation_angle_deg(R), 180.0)
    assert np.allclose(np.abs(rotmat_to_quat_wxyz(R)), [0, 0, 0, 1], atol=1e-12)
    assert np.isclose(rotation_angle_deg(axis_angle_to_rotmat_np(np.array([0.1, 0, 0]))), np.degrees(0.1))


def test_torch_rodrigues_matches_numpy_and_has_finite_gradient_at_zero():
    v = torch.tensor([[0.3, -0.2, 0.5], [0.0, 0.0, 0.0], [1e-5, 0, 0]], dtype=torch.float64, requires_grad=True)
    R = axis_angle_to_rotmat(v)
    assert np.allclose(R.detach().numpy(), axis_angle_to_rotmat_np(v.detach().numpy()), atol=1e-12)
    R.sum().backward()
    assert torch.isfinite(v.grad).all()


def test_look_at_points_the_optical_axis_at_the_target():
    T = look_at_cam_from_world(np.array([5.0, 0, 1]), np.array([0.0, 0, 1]))
    assert np.allclose(camera_centers(T[None])[0], [5, 0, 1])
    x = T[:3, :3] @ np.array([0.0, 0, 1]) + T[:3, 3]
    assert np.allclose(x[:2], 0) and x[2] > 0
    up = T[:3, :3] @ np.array([0, 0, 1.0])
    assert up[1] < 0, "world up must point up in the image (negative y)"
    assert np.allclose(invert_rigid(T) @ T, np.eye(4))


def test_umeyama_recovers_a_similarity_with_weights_and_outliers(rng):
    src = rng.normal(size=(50, 3))
    R = axis_angle_to_rotmat_np(np.array([0.4, -1.0, 0.2]))
    dst = 2.5 * src @ R.T + [1, 2, 3]
    dst[:5] += 10  # outliers with zero weight must not matter
    w = np.ones(50)
    w[:5] = 0
    s, R_est, t = umeyama(src, dst, w)
    assert np.isclose(s, 2.5) and np.allclose(R_est, R) and np.allclose(t, [1, 2, 3])
