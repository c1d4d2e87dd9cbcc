# SPDX-License-Identifier: GPL-3.0-or-later
"""Rotation helpers: algebra, Euler conversion, swing-twist decomposition."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from twist_refiner.core import quaternion as Q

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
raw4 = arrays(np.float64, (8, 4), elements=finite).filter(lambda a: np.all(np.linalg.norm(a, axis=1) > 1e-3))
raw3 = arrays(np.float64, (3,), elements=finite).filter(lambda a: np.linalg.norm(a) > 1e-3)
ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def same_rotation(a, b, tol=1e-9):
    return np.all(np.degrees(Q.angle_between(a, b)) < tol)


@given(raw4, raw4)
def test_multiply_matches_matrix_product(a, b):
    a, b = Q.normalize(a), Q.normalize(b)
    np.testing.assert_allclose(Q.to_matrix(Q.multiply(a, b)), Q.to_matrix(a) @ Q.to_matrix(b), atol=1e-12)


@given(raw4, raw3)
def test_rotate_matches_matrix(q, v):
    q = Q.normalize(q)
    np.testing.assert_allclose(Q.rotate(q, v), Q.to_matrix(q) @ v, atol=1e-12)


@given(raw4, raw4)
def test_a_sandwich_is_the_two_products(r, q):
    """r ⊗ q ⊗ r*, component for component (the sign of q kept), for each r against many q."""
    r, q = Q.normalize(r), Q.normalize(q)
    for one in r:
        np.testing.assert_allclose(Q.sandwich(one, q), Q.multiply(Q.multiply(one, q), Q.conjugate(one)), atol=1e-12)


@given(raw4)
def test_matrix_round_trip(q):
    q = Q.normalize(q)
    assert same_rotation(Q.from_matrix(Q.to_matrix(q)), q, 1e-6)


@pytest.mark.parametrize("order", ORDERS)
@given(q=raw4)
def test_euler_round_trip_every_order(order, q):
    q = Q.normalize(q)
    assert same_rotation(Q.from_euler(Q.to_euler(q, order), order), q, 1e-5)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_follows_reference_across_180(order):
    # A Z spin through ±180°: the plain conversion jumps by 360°, the referenced one does not.
    angles = np.radians(np.linspace(150.0, 210.0, 61))
    euler = np.zeros((61, 3))
    euler[:, 2] = angles
    q = Q.from_euler(euler, order)
    out = Q.to_euler(q, order, reference=euler)
    assert np.max(np.abs(np.diff(out, axis=0))) < np.radians(5.0)
    np.testing.assert_allclose(out, euler, atol=1e-9)


def test_euler_order_is_blender_convention():
    # Blender 'XYZ' applies X first: R = Rz @ Ry @ Rx.
    e = np.radians([30.0, 40.0, 50.0])
    rx, ry, rz = (Q.to_matrix(Q.from_axis_angle(np.eye(3)[i], e[i])) for i in range(3))
    np.testing.assert_allclose(Q.to_matrix(Q.from_euler(e, "XYZ")), rz @ ry @ rx, atol=1e-12)
    np.testing.assert_allclose(Q.to_matrix(Q.from_euler(e, "ZYX")), rx @ ry @ rz, atol=1e-12)


@given(raw4, raw3)
def test_swing_twist_decomposition(q, axis):
    q = Q.normalize(q)
    axis = axis / np.linalg.norm(axis)
    swing, twist = Q.swing_twist(q, axis)
    assert same_rotation(Q.multiply(swing, twist), q, 1e-6)
    np.testing.assert_allclose(swing[:, 1:] @ axis, 0.0, atol=1e-9)  # swing axis ⟂ axis
    np.testing.assert_allclose(np.cross(twist[:, 1:], axis), 0.0, atol=1e-9)  # twist about axis
    # The projection form gives the direct method's twist angle wherever the twist is
    # defined (not at a 180° swing, where w and the axial part both vanish).
    direct = 2.0 * np.arctan2(twist[:, 1:] @ axis, twist[:, 0])
    defined = q[:, 0] ** 2 + (q[:, 1:] @ axis) ** 2 > 1e-6
    np.testing.assert_allclose(np.abs(Q.wrap(Q.twist_angle(q, axis) - direct))[defined], 0.0, atol=1e-6)


def test_swing_twist_at_the_singular_configuration_is_finite_and_exact():
    axis = np.array([0.0, 1.0, 0.0])
    # Turning the axis by exactly 180° (about X), with and without an extra twist about Y.
    q = np.stack(
        (
            Q.from_axis_angle([1, 0, 0], np.pi),
            Q.multiply(Q.from_axis_angle([1, 0, 0], np.pi), Q.from_axis_angle(axis, 0.7)),
        )
    )
    swing, twist = Q.swing_twist(q, axis)
    assert np.all(np.isfinite(swing)) and np.all(np.isfinite(twist))
    assert same_rotation(Q.multiply(swing, twist), q, 1e-6)
    assert np.all(np.isfinite(Q.twist_swing_angles(q, axis)[0]))


def test_twist_and_swing_angles_of_known_rotations():
    axis = np.array([0.0, 1.0, 0.0])
    q = Q.multiply(Q.from_axis_angle([1, 0, 0], np.radians(30)), Q.from_axis_angle(axis, np.radians(-70)))
    twist, swing = Q.twist_swing_angles(q, axis)
    assert np.degrees(twist) == pytest.approx(-70.0)
    assert np.degrees(swing) == pytest.approx(30.0)
    assert np.degrees(Q.twist_angle(-q, axis)) == pytest.approx(-70.0)  # sign-insensitive


def test_wrap_range():
    a = np.array([np.pi, -np.pi, 3 * np.pi, -3.5 * np.pi, 0.0, 1e-300])
    out = Q.wrap(a)
    assert np.all(out > -np.pi) and np.all(out <= np.pi)
    np.testing.assert_allclose(out, [np.pi, np.pi, np.pi, np.pi / 2, 0.0, 1e-300])
    assert Q.wrap_degrees(np.array([-180.0, 190.0]))[1] == pytest.approx(-170.0)


def test_angle_between_is_accurate_for_tiny_angles_and_sign_insensitive():
    a = Q.identity((2,))
    b = Q.from_axis_angle(np.array([[0, 0, 1.0], [1.0, 0, 0]]), np.array([1e-9, 3.0]))
    np.testing.assert_allclose(Q.angle_between(a, b), [1e-9, 3.0], rtol=1e-6)
    np.testing.assert_allclose(Q.angle_between(a, -b), [1e-9, 3.0], rtol=1e-6)


@given(raw4)
def test_make_continuous_keeps_rotations_in_one_hemisphere(q):
    q = Q.normalize(q)
    out = Q.make_continuous(q)
    assert np.all(np.sum(out[1:] * out[:-1], axis=1) >= 0.0)
    assert same_rotation(out, q)


def test_zero_inputs_do_not_produce_nan():
    assert np.all(Q.normalize(np.zeros((2, 4))) == Q.identity((2,)))
    assert np.all(Q.normalize_vector(np.zeros(3)) == 0.0)
    axis, angle = Q.to_axis_angle(Q.identity((1,)))
    assert np.all(np.isfinite(axis)) and angle[0] == 0.0
