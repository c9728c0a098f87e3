"""The nonlinear model of eqs. (1)-(4) and (16), and the geometry of docs/model.md."""
from __future__ import annotations

import math

import numpy as np

import pipebot.designer.model as designer_model
from hypothesis import given, settings, strategies as st

from pipebot.designer.model import RobotParams, derivatives, drag_force, rotation, tilt_moments, wheel_speeds

angles = st.floats(-0.6, 0.6)


def params(paper_config, **changes) -> RobotParams:
    p = RobotParams.from_config(paper_config)
    return RobotParams(**{**p.__dict__, **changes})


def test_drag_opposes_motion_relative_to_the_water(paper_config):
    """Eq. (1) as printed is never negative; the model's drag always opposes V_r - V_f."""
    p = params(paper_config, flow_velocity_mps=0.2)
    assert drag_force(p, 0.5) < 0 < drag_force(p, -0.1)
    assert drag_force(p, 0.2) == 0.0
    rel = 0.3
    magnitude = 0.5 * p.water_density_kgpm3 * p.drag_coefficient * p.frontal_area_m2 * rel ** 2
    assert math.isclose(abs(drag_force(p, 0.5)), magnitude)


def test_arm_reaches_the_wall(paper_config):
    """L_a cos(theta) + R = D/2 (docs/model.md)."""
    p = RobotParams.from_config(paper_config)
    assert math.isclose(p.arm_length_m * math.cos(p.arm_angle_rad) + p.wheel_radius_m, p.diameter_m / 2)
    radial = np.hypot(*p.contact_points_body()[:, 1:].T)
    np.testing.assert_allclose(radial, p.diameter_m / 2)


@settings(max_examples=50, deadline=None)
@given(angles, st.floats(-5, 5), st.floats(-5, 5))
def test_phi_moment_has_the_form_of_eq3(paper_config, phi, tau2, tau3):
    """With psi = 0: M_y = F3 L cos(theta - phi) - F2 L cos(theta + phi), eq. (3)'s structure."""
    p = RobotParams.from_config(paper_config)
    z = math.sqrt(3.0) * p.diameter_m / 4.0
    lever = math.hypot(z, p.contact_offset_m)
    theta = math.atan2(p.contact_offset_m, z)
    m_y, _ = tilt_moments(p, phi, 0.0, np.array([0.0, tau2, tau3]))
    expected = (tau3 * lever * math.cos(theta - phi) - tau2 * lever * math.cos(theta + phi)) / p.wheel_radius_m
    assert math.isclose(m_y, expected, rel_tol=1e-9, abs_tol=1e-9)


@settings(max_examples=50, deadline=None)
@given(angles, st.floats(-5, 5))
def test_psi_moment_of_wheel_1_has_the_form_of_eq4(paper_config, psi, tau1):
    """With phi = 0: wheel 1 gives M_z = -F1 L cos(theta_1 + psi), eq. (4)'s last term."""
    p = RobotParams.from_config(paper_config)
    lever = math.hypot(p.diameter_m / 2, p.contact_offset_m)
    theta = math.atan2(p.contact_offset_m, p.diameter_m / 2)
    _, m_z = tilt_moments(p, 0.0, psi, np.array([tau1, 0.0, 0.0]))
    assert math.isclose(m_z, -tau1 / p.wheel_radius_m * lever * math.cos(theta + psi), rel_tol=1e-9, abs_tol=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.floats(-5, 5))
def test_equal_torques_drive_without_tilting(paper_config, tau):
    """At x_s = 0 equal wheel torques give no moment: the PID part moves, the LQR part tilts."""
    p = RobotParams.from_config(paper_config)
    m_y, m_z = tilt_moments(p, 0.0, 0.0, np.full(3, tau))
    assert abs(m_y) < 1e-12 and abs(m_z) < 1e-12
    d = derivatives(p, np.array([0, 0.1, 0, 0, 0, 0.0]), np.full(3, tau))
    assert math.isclose(d[1], (3 * tau / p.wheel_radius_m + drag_force(p, 0.1)) / p.mass_kg)


def test_wheel_speed_is_eq16(paper_config):
    p = RobotParams.from_config(paper_config)
    np.testing.assert_allclose(wheel_speeds(p, 0.5), [10.0, 10.0, 10.0])


def test_published_gain_rows_cancel_in_the_axial_force(paper_design):
    """The stabilizer's three torques sum to zero, so it does not fight the velocity loop."""
    np.testing.assert_allclose(paper_design.lqr.K.sum(axis=0), 0.0, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(angles, angles, st.lists(st.floats(-10, 10), min_size=3, max_size=3))
def test_expanded_moments_equal_the_rotation_matrix_cross_product(paper_config, phi, psi, tau):
    """tilt_moments writes the rotation out by hand; here it is done with matrices."""
    p = RobotParams.from_config(paper_config)
    points = rotation(phi, psi) @ p.contact_points_body().T
    forces = np.array([[t / p.wheel_radius_m, 0.0, 0.0] for t in tau])
    m = sum(np.cross(points[:, i], forces[i]) for i in range(3))
    m_y, m_z = tilt_moments(p, phi, psi, np.array(tau))
    assert math.isclose(m_y, m[1], rel_tol=1e-9, abs_tol=1e-12)
    assert math.isclose(m_z, m[2], rel_tol=1e-9, abs_tol=1e-12)
    assert abs(m[0]) < 1e-9  # axial forces have no moment about the axis


def test_derivatives_is_derivatives_tuple_with_arrays(paper_config):
    p = RobotParams.from_config(paper_config)
    s, tau = (0.1, 0.4, 0.2, -0.3, -0.1, 0.5), (1.0, -2.0, 0.5)
    np.testing.assert_array_equal(derivatives(p, np.array(s), np.array(tau)), np.array(designer_model.derivatives_tuple(p, s, tau)))
