"""Model equations of arssmc.core.kinematics (eq. 5 corrected, B W, g g^T, closed-form g+)."""

import math
from pathlib import Path

import numpy as np
import pytest

import arssmc
from arssmc.core import kinematics as K
from arssmc.core.spec import load_spec

PAPER = Path(arssmc.__file__).parent / "profiles" / "paper.toml"


@pytest.fixture(scope="module")
def robot():
    return load_spec(PAPER).robot


def test_eq5_inverse_kinematics_round_trip(robot):
    rng = np.random.default_rng(5)
    L, R = robot.lever_m, robot.wheel_radius_m
    W = K.w_matrix(L)
    E5 = K.eq5_matrix(R, robot.half_length_m, robot.half_width_m)
    for _ in range(20):
        v_r = rng.normal(size=3)
        thetadot = W @ v_r / R  # wheel angular speeds
        np.testing.assert_allclose(E5 @ thetadot, v_r, rtol=0, atol=1e-12)
        np.testing.assert_allclose(K.wheel_rim_speeds(v_r, L), W @ v_r, rtol=0, atol=1e-12)
    np.testing.assert_allclose(E5 @ (W / R), np.eye(3), atol=1e-12)  # eq. 5 is W's left inverse


def test_eq5_third_row_is_one_over_a_plus_b(robot):
    E5 = K.eq5_matrix(1.0, robot.half_length_m, robot.half_width_m)
    L = robot.half_length_m + robot.half_width_m
    np.testing.assert_allclose(E5[2] * 4, [1 / L, -1 / L, -1 / L, 1 / L])


def test_back_emf_is_pure_damping(robot):
    L = robot.lever_m
    np.testing.assert_allclose(K.b_matrix(L) @ K.w_matrix(L), np.diag([2.0, 2.0, 2 * L * L]),
                               atol=1e-15)


def test_g_rows_orthogonal_constant_gram(robot):
    gt = robot.alpha_n_per_v / (2 * robot.mass_kg)
    gr = robot.alpha_n_per_v * robot.lever_m / (2 * robot.inertia_kgm2)
    want = np.diag([4 * gt**2, 4 * gt**2, 4 * gr**2])
    for phi in np.linspace(-7, 7, 29):
        g = K.g_matrix(phi, robot)
        np.testing.assert_allclose(g @ g.T, want, rtol=1e-12, atol=1e-18)


def test_closed_form_pinv_equals_numpy_pinv(robot):
    rng = np.random.default_rng(7)
    for _ in range(50):
        phi = rng.uniform(-2 * math.pi, 2 * math.pi)
        v = rng.normal(scale=3.0, size=3)
        g = K.g_matrix(phi, robot)
        u = np.array(K.g_pinv_apply(phi, v, robot))
        np.testing.assert_allclose(u, np.linalg.pinv(g) @ v, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(g @ u, v, rtol=1e-12, atol=1e-12)  # right inverse


def test_frames_round_trip():
    for phi in (-3.0, -0.4, 0.0, 1.2, 2.9):
        bx, by = K.body_from_world(phi, 0.7, -0.2)
        np.testing.assert_allclose(K.world_from_body(phi, bx, by), (0.7, -0.2), atol=1e-15)


def test_f_vector_matches_formula(robot):
    """f at phi = 0, psi = 0: pure damping plus -F_ex/M on x and the lever torque a F_ex / I."""
    M, I, beta, L = robot.mass_kg, robot.inertia_kgm2, robot.beta_kg_per_s, robot.lever_m
    f = K.f_vector((0, 0, 0), (0.1, -0.2, 0.3), robot, f_ex=1.5)
    assert f[0] == pytest.approx((-(robot.friction_x + 2 * beta) * 0.1 - 1.5) / M)
    assert f[1] == pytest.approx(-(robot.friction_y + 2 * beta) * -0.2 / M)
    assert f[2] == pytest.approx((-(robot.friction_z + 2 * beta * L * L) * 0.3
                                  + 1.5 * robot.half_length_m) / I)
