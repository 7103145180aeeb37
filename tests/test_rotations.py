"""cgvu.rotations: Euler / matrix / 6D conversions and the conventions its docstring pins."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cgvu import rotations as R
from tests.elementary import ELEMENTARY, rx, ry, rz


def random_rotations(n, seed=0):
    """(n, 3, 3) random proper rotations (QR of Gaussian matrices, det fixed to +1)."""
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.standard_normal((n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=-2, axis2=-1))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1
    return q


def angles_away_from_gimbal_lock(order, n, seed=0):
    """Euler angles whose middle angle keeps a margin from the singular values (Tait-Bryan: +-90 deg,
    proper Euler: 0 and 180 deg)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-np.pi + 0.1, np.pi - 0.1, size=(n, 3))
    if order[0] == order[2]:  # proper Euler: middle angle in (0, pi)
        a[:, 1] = rng.uniform(0.2, np.pi - 0.2, size=n)
    else:
        a[:, 1] = rng.uniform(-np.pi / 2 + 0.2, np.pi / 2 - 0.2, size=n)
    return a


def test_there_are_twelve_orders():
    assert len(R.EULER_ORDERS) == 12 and len(set(R.EULER_ORDERS)) == 12
    assert {"ZXY", "XYZ", "ZYX", "XYX", "ZXZ"} <= set(R.EULER_ORDERS)


@pytest.mark.parametrize("order", R.EULER_ORDERS)
def test_euler_matrix_round_trip_all_orders(order):
    angles = angles_away_from_gimbal_lock(order, 200, seed=hash(order) % 2**32)
    m = R.euler_to_matrix(angles, order)
    assert m.dtype == np.float64 and m.shape == (200, 3, 3)
    back = R.matrix_to_euler(m, order)
    np.testing.assert_allclose(back, angles, atol=1e-10)  # unique solution away from gimbal lock
    np.testing.assert_allclose(R.euler_to_matrix(back, order), m, atol=1e-12)


@pytest.mark.parametrize("order", R.EULER_ORDERS)
def test_intrinsic_convention_is_product_in_channel_order(order):
    """Intrinsic, read left to right: order "ZXY" with angles (z, x, y) is Rz(z) @ Rx(x) @ Ry(y)."""
    a = np.array([0.3, -0.7, 1.1])
    expected = ELEMENTARY[order[0]](a[0]) @ ELEMENTARY[order[1]](a[1]) @ ELEMENTARY[order[2]](a[2])
    np.testing.assert_allclose(R.euler_to_matrix(a, order), expected, atol=1e-14)


def test_bvh_zxy_channels_explicit():
    """BVH channels ``Zrotation Xrotation Yrotation`` = (30, 45, 60) degrees: R = Rz @ Rx @ Ry, and it
    is not the extrinsic product Ry @ Rx @ Rz."""
    z, x, y = np.deg2rad([30.0, 45.0, 60.0])
    m = R.euler_to_matrix([z, x, y], "ZXY")
    np.testing.assert_allclose(m, rz(z) @ rx(x) @ ry(y), atol=1e-14)
    assert not np.allclose(m, ry(y) @ rx(x) @ rz(z), atol=1e-3)
    # column-vector convention: rotating the x axis by Rz(90 deg) gives the y axis
    np.testing.assert_allclose(R.euler_to_matrix([np.pi / 2, 0, 0], "ZXY") @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_matrix_6d_round_trip():
    m = random_rotations(500)
    d6 = R.matrix_to_6d(m)
    assert d6.shape == (500, 6)
    np.testing.assert_allclose(R.sixd_to_matrix(d6), m, atol=1e-12)
    angles = angles_away_from_gimbal_lock("ZXY", 50)
    np.testing.assert_allclose(R.sixd_to_euler(R.euler_to_6d(angles, "ZXY"), "ZXY"), angles, atol=1e-10)


def test_6d_convention_is_first_two_rows():
    """Paper sec. 3.1: 6D = first two ROWS of R. For Rz(30 deg) = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    that is (c, -s, 0, s, c, 0); the column convention (Zhou et al.) would give (c, s, 0, -s, c, 0)."""
    c, s = np.sqrt(3) / 2, 0.5
    d6 = R.euler_to_6d(np.deg2rad([30.0, 0.0, 0.0]), "ZXY")
    np.testing.assert_allclose(d6, [c, -s, 0.0, s, c, 0.0], atol=1e-15)
    columns = np.array([c, s, 0.0, -s, c, 0.0])
    assert not np.allclose(d6, columns, atol=1e-3)
    # a general rotation: rows, flattened row-major, and different from its transpose's
    m = random_rotations(1, seed=3)[0]
    np.testing.assert_array_equal(R.matrix_to_6d(m), np.concatenate([m[0], m[1]]))
    assert not np.allclose(R.matrix_to_6d(m), R.matrix_to_6d(m.T))
    # and back: the 6D vector of rows rebuilds R, not R.T
    np.testing.assert_allclose(R.sixd_to_matrix(np.array([c, -s, 0.0, s, c, 0.0])), rz(np.pi / 6), atol=1e-15)


def test_gram_schmidt_gives_proper_rotation_for_noisy_input():
    rng = np.random.default_rng(1)
    noisy = R.matrix_to_6d(random_rotations(1000, seed=2)) + 0.3 * rng.standard_normal((1000, 6))
    noisy[:10] = rng.standard_normal((10, 6)) * 50  # far from any rotation, arbitrary scale
    m = R.sixd_to_matrix(noisy)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    # Gram-Schmidt keeps the direction of the first row exactly
    np.testing.assert_allclose(m[:, 0], noisy[:, :3] / np.linalg.norm(noisy[:, :3], axis=-1, keepdims=True), atol=1e-12)
    mt = R.sixd_to_matrix(torch.tensor(noisy))
    np.testing.assert_allclose(torch.linalg.det(mt).numpy(), 1.0, atol=1e-12)


def test_torch_and_numpy_agree():
    rng = np.random.default_rng(4)
    d6 = rng.standard_normal((4, 7, 6))
    m_np = R.sixd_to_matrix(d6)
    m_t = R.sixd_to_matrix(torch.tensor(d6))
    assert isinstance(m_t, torch.Tensor) and m_t.shape == (4, 7, 3, 3) and m_t.dtype == torch.float64
    np.testing.assert_allclose(m_t.numpy(), m_np, atol=1e-12)
    rot = random_rotations(20)
    d6_t = R.matrix_to_6d(torch.tensor(rot))
    assert isinstance(d6_t, torch.Tensor)
    np.testing.assert_array_equal(d6_t.numpy(), R.matrix_to_6d(rot))
    # float32 stays float32 on the torch path (the model runs in float32)
    assert R.sixd_to_matrix(torch.tensor(d6, dtype=torch.float32)).dtype == torch.float32


def test_torch_path_gradients():
    d6 = torch.tensor(np.random.default_rng(5).standard_normal((3, 6)), dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(R.sixd_to_matrix, (d6,), eps=1e-6, atol=1e-6)
    # corner cases: the identity, rows already orthonormal, a 180-degree rotation, a tiny first row
    corners = torch.tensor(
        [
            [1.0, 0, 0, 0, 1, 0],
            [-1.0, 0, 0, 0, -1, 0],
            [1e-3, 0, 0, 0, 1, 0],
            [1.0, 1.0, 0, 1, 1, 1e-3],  # nearly parallel rows
        ],
        dtype=torch.float64,
        requires_grad=True,
    )
    out = R.sixd_to_matrix(corners)
    (out * torch.arange(9, dtype=torch.float64).reshape(3, 3)).sum().backward()
    assert torch.isfinite(corners.grad).all()
    assert torch.autograd.gradcheck(R.sixd_to_matrix, (corners[:3].detach().requires_grad_(),), eps=1e-7, atol=1e-5)


@pytest.mark.parametrize(
    "call, arg",
    [
        (lambda a: R.euler_to_matrix(a, "ZXY"), np.zeros((5, 4))),
        (lambda a: R.euler_to_matrix(a, "ZXY"), np.zeros(2)),
        (lambda a: R.matrix_to_euler(a, "ZXY"), np.zeros((5, 3, 4))),
        (lambda a: R.matrix_to_euler(a, "ZXY"), np.zeros(9)),
        (R.matrix_to_6d, np.zeros((5, 2, 3))),
        (R.matrix_to_6d, torch.zeros(5, 3, 2)),
        (R.sixd_to_matrix, np.zeros((5, 5))),
        (R.sixd_to_matrix, torch.zeros(5, 9)),
        (lambda a: R.sixd_to_euler(a, "ZXY"), np.zeros(3)),
    ],
)
def test_bad_shapes_raise_value_error(call, arg):
    with pytest.raises(ValueError, match="shape"):
        call(arg)


@pytest.mark.parametrize("order", ["zxy", "ZZY", "XY", "ZXYZ", "ABC"])
def test_bad_order_raises_value_error(order):
    with pytest.raises(ValueError, match="Euler order"):
        R.euler_to_matrix(np.zeros(3), order)
    with pytest.raises(ValueError, match="Euler order"):
        R.matrix_to_euler(np.eye(3), order)


def test_batch_shapes_preserved():
    a = np.zeros((2, 3, 4, 3))
    assert R.euler_to_matrix(a, "XYZ").shape == (2, 3, 4, 3, 3)
    assert R.euler_to_6d(a, "XYZ").shape == (2, 3, 4, 6)
    assert R.sixd_to_euler(np.tile([1.0, 0, 0, 0, 1, 0], (2, 5, 1)), "ZXY").shape == (2, 5, 3)
    assert R.euler_to_matrix(np.zeros((0, 3)), "ZXY").shape == (0, 3, 3)


@pytest.mark.parametrize("order", R.EULER_ORDERS)
def test_valid_rotations_give_the_same_angles_without_scipys_checks(order):
    """``valid=True`` (the generator's Gram-Schmidt output, 4x faster) skips scipy's
    orthogonalisation: on proper rotations the angles are the checked path's, to the last bit or
    rounding; the rotations they encode are the same."""
    rng = np.random.default_rng(3)
    m = R.sixd_to_matrix(rng.standard_normal((2000, 6)))
    fast, checked = R.matrix_to_euler(m, order, valid=True), R.matrix_to_euler(m, order)
    np.testing.assert_allclose(fast, checked, rtol=0, atol=1e-12)
    np.testing.assert_allclose(R.euler_to_matrix(fast, order), m, atol=1e-12)


def test_numpy_gram_schmidt_is_the_vector_formula_bit_for_bit():
    """The numpy path works component by component (2x faster); it computes exactly what
    normalise / project out / cross over the last axis does, including the clamp of a zero row."""
    rng = np.random.default_rng(3)
    d6 = rng.normal(size=(50, 7, 6)) * rng.uniform(1e-3, 10, size=(50, 7, 1))
    d6[0, 0, :3] = 0.0  # a zero first row: the clamp
    d6[1, 0, 3:] = d6[1, 0, :3] * 2.0  # parallel rows: the second is projected to zero
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / np.maximum(np.linalg.norm(a1, axis=-1, keepdims=True), 1e-12)
    a2 = a2 - (b1 * a2).sum(-1, keepdims=True) * b1
    b2 = a2 / np.maximum(np.linalg.norm(a2, axis=-1, keepdims=True), 1e-12)
    want = np.stack([b1, b2, np.cross(b1, b2)], axis=-2)
    got = R.sixd_to_matrix(d6)
    assert got.shape == (50, 7, 3, 3) and got.dtype == np.float64
    assert np.array_equal(got, want)
    assert np.array_equal(R.sixd_to_matrix(d6[3, 2]), want[3, 2])  # one 6D vector


def test_slerp_of_pairs_goes_each_pair_s_way():
    """slerp on (n, 3, 3) pairs: each row the rotation w of the way along its own pair's shorter
    arc, the same as slerp of that one pair."""
    from scipy.spatial.transform import Rotation

    a = Rotation.random(5, random_state=1).as_matrix()
    b = Rotation.random(5, random_state=2).as_matrix()
    w = np.linspace(0, 1, 5)
    got = R.slerp(a, b, w)
    for k in range(5):
        assert np.allclose(got[k], R.slerp(a[k], b[k], w[k : k + 1])[0], atol=1e-12)
    assert np.allclose(got[0], a[0]) and np.allclose(got[-1], b[-1])
