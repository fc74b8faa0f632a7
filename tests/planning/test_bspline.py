"""B-spline evaluation, derivatives and fitting."""

import numpy as np
import pytest

from jitgym.planning.bspline import UniformBspline, boundary_control_points, fit_bspline


@pytest.fixture
def spline() -> UniformBspline:
    rng = np.random.default_rng(0)
    return UniformBspline(np.cumsum(rng.normal(0, 0.4, (12, 3)), axis=0), 0.2)


def test_position_at_knots(spline):
    q = spline.control_points_m
    knots = np.arange(spline.num_segments + 1) * spline.knot_span_s
    expected = (q[:-2] + 4 * q[1:-1] + q[2:]) / 6
    np.testing.assert_allclose(spline.position(knots), expected, atol=1e-12)
    assert spline.duration_s == pytest.approx(9 * 0.2)


@pytest.mark.parametrize("derivative", [1, 2, 3])
def test_derivatives_match_finite_differences(spline, derivative):
    # Times inside spans, away from the knots where acceleration has kinks.
    t = (np.arange(spline.num_segments) + np.linspace(0.2, 0.8, spline.num_segments)) * 0.2
    h = 1e-5
    lower = spline.evaluate(t + h, derivative - 1)
    upper = spline.evaluate(t - h, derivative - 1)
    numeric = (lower - upper) / (2 * h)
    np.testing.assert_allclose(spline.evaluate(t, derivative), numeric, rtol=1e-5, atol=1e-6)


def test_derivative_control_points_and_limits(spline):
    dt = spline.knot_span_s
    q = spline.control_points_m
    np.testing.assert_allclose(spline.derivative_control_points(1), (q[1:] - q[:-1]) / dt)
    # A cubic B-spline's acceleration interpolates its acceleration control points at knots.
    knots = np.arange(spline.num_segments + 1) * dt
    np.testing.assert_allclose(
        spline.acceleration(knots), spline.derivative_control_points(2), atol=1e-9
    )
    dense = spline.sample_times(64)
    assert spline.max_acceleration("axis") == pytest.approx(
        np.max(np.abs(spline.acceleration(dense))), rel=1e-9
    )
    assert spline.max_velocity("norm") == pytest.approx(
        np.max(np.linalg.norm(spline.velocity(dense), axis=1)), rel=1e-3
    )


def test_times_are_clamped(spline):
    np.testing.assert_allclose(spline.position([-1.0]), spline.position([0.0]))
    np.testing.assert_allclose(spline.position([99.0]), spline.position([spline.duration_s]))


def test_boundary_control_points_give_the_state():
    q = boundary_control_points([1.0, 2.0, 3.0], [0.5, -1.0, 0.2], [0.3, 0.1, -2.0], 0.25)
    spline = UniformBspline(np.vstack([q, q[-1] + [[0.1, 0, 0]]]), 0.25)
    np.testing.assert_allclose(spline.position([0.0])[0], [1.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(spline.velocity([0.0])[0], [0.5, -1.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(spline.acceleration([0.0])[0], [0.3, 0.1, -2.0], atol=1e-12)


def test_fit_reproduces_a_cubic_polynomial_exactly():
    coefficients = np.array(
        [[0.5, -1.0, 2.0], [1.0, 0.3, 0.0], [-0.4, 0.2, 0.1], [0.05, -0.02, 0.01]]
    )  # p(t) = c0 + c1 t + c2 t² + c3 t³

    def polynomial(t, derivative=0):
        t = np.asarray(t)[:, None]
        if derivative == 0:
            return (
                coefficients[0]
                + coefficients[1] * t
                + coefficients[2] * t**2
                + coefficients[3] * t**3
            )
        if derivative == 1:
            return coefficients[1] + 2 * coefficients[2] * t + 3 * coefficients[3] * t**2
        return 2 * coefficients[2] + 6 * coefficients[3] * t

    dt = 0.3
    t = np.arange(11) * dt
    fitted = fit_bspline(
        polynomial(t),
        dt,
        polynomial([0.0], 1)[0],
        polynomial([0.0], 2)[0],
        polynomial([t[-1]], 1)[0],
        polynomial([t[-1]], 2)[0],
    )
    dense = np.linspace(0, t[-1], 97)
    np.testing.assert_allclose(fitted.position(dense), polynomial(dense), atol=1e-9)
    np.testing.assert_allclose(fitted.velocity(dense), polynomial(dense, 1), atol=1e-9)


def test_fit_holds_boundary_states_exactly_on_noisy_samples():
    rng = np.random.default_rng(3)
    t = np.arange(15) * 0.2
    samples = np.stack([np.sin(t), np.cos(t), 0.1 * t], 1) + rng.normal(0, 0.02, (15, 3))
    v0, a0, v1, a1 = [0.2, 1.0, 0.0], [0.0, 0.0, 0.5], [-1.0, 0.0, 0.1], [0.0, 0.0, 0.0]
    fitted = fit_bspline(samples, 0.2, v0, a0, v1, a1)
    end = [fitted.duration_s]
    np.testing.assert_allclose(fitted.position([0.0])[0], samples[0], atol=1e-12)
    np.testing.assert_allclose(fitted.velocity([0.0])[0], v0, atol=1e-12)
    np.testing.assert_allclose(fitted.acceleration([0.0])[0], a0, atol=1e-12)
    np.testing.assert_allclose(fitted.position(end)[0], samples[-1], atol=1e-12)
    np.testing.assert_allclose(fitted.velocity(end)[0], v1, atol=1e-12)
    np.testing.assert_allclose(fitted.acceleration(end)[0], a1, atol=1e-12)
    assert np.max(np.abs(fitted.position(t) - samples)) < 0.1


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="K >= 4"):
        UniformBspline(np.zeros((3, 3)), 0.1)
    with pytest.raises(ValueError, match="knot_span_s"):
        UniformBspline(np.zeros((5, 3)), 0.0)
    with pytest.raises(ValueError, match="derivative"):
        UniformBspline(np.zeros((5, 3)), 0.1).evaluate([0.0], 4)
