"""Model of eq. 34/36: analytic Jacobians against central differences, SDC reproduces f."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from lqd_hil.config import Config
from lqd_hil.model import DockingModel, h, sinc, wrap_angle, wrap_angles

MODEL = DockingModel.from_config(Config())

states = st.tuples(
    st.floats(0.4, 8.0), st.floats(-1.2, 1.2), st.floats(-1.2, 1.2), st.floats(0.0, 0.5)
).map(np.array)
inputs = st.tuples(st.floats(-0.28, 0.28), st.floats(0.0, 0.3)).map(np.array)


def _num_jac(fun, x, eps=1e-6):
    cols = []
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = eps * max(1.0, abs(x[i]))
        cols.append((fun(x + dx) - fun(x - dx)) / (2 * dx[i]))
    return np.stack(cols, axis=-1)


def _close(a, b, rel=1e-6):
    scale = max(1.0, float(np.max(np.abs(b))))
    return float(np.max(np.abs(a - b))) <= rel * scale


@settings(max_examples=200, deadline=None)
@given(states, inputs)
def test_jacobians_match_central_differences(x, u):
    assert _close(MODEL.jac_x(x, u), _num_jac(lambda y: MODEL.f(y, u), x))
    assert _close(MODEL.jac_u(x, u), _num_jac(lambda w: MODEL.f(x, w), u))


@settings(max_examples=200, deadline=None)
@given(states, inputs)
def test_jacobian_derivatives_match_central_differences(x, u):
    d_x, d_u = MODEL.jac_x_derivatives(x, u)
    num_x = _num_jac(lambda y: MODEL.jac_x(y, u), x)  # (4,4,4) with the derivative index last
    num_u = _num_jac(lambda w: MODEL.jac_x(x, w), u)
    assert _close(np.moveaxis(d_x, 0, -1), num_x, rel=1e-5)
    assert _close(np.moveaxis(d_u, 0, -1), num_u, rel=1e-5)


def test_range_floor_bounds_the_jacobian():
    x = np.array([0.01, 0.2, 0.0, 0.3])
    f_jac = MODEL.jac_x(x, np.zeros(2))
    assert np.all(np.isfinite(f_jac))
    assert abs(f_jac[1, 0]) <= 0.3 / MODEL.rho_floor_m**2


@settings(max_examples=200, deadline=None)
@given(states, st.floats(0.0, 0.3))
def test_sdc_factorisation_reproduces_f_at_straight_steering(x, v_c):
    # At rho >= rho_min and V >= v_min the factorisation is exact for delta = 0.
    u = np.array([0.0, v_c])
    a, b = MODEL.sdc(x, rho_min_m=0.0, v_min_m_s=0.0)
    assert np.allclose(a @ x + b @ u, MODEL.f(x, u), atol=1e-12)


def test_sdc_has_no_range_to_steering_coupling():
    # The raw Jacobian couples rho to steering through V sin(e); the SDC form must not.
    for e in (-0.1, 0.1):
        a, _ = MODEL.sdc(np.array([4.0, e, 0.0, 0.3]), 0.5, 0.3)
        assert a[0, 1] == 0.0 and a[0, 2] == 0.0 and a[1, 0] == 0.0


def test_measurement_and_wrapping():
    x = np.array([3.0, 0.3, 0.1, 0.2])
    assert np.allclose(h(x), [0.2, 0.1, 0.2])
    assert math.isclose(wrap_angle(3 * math.pi), -math.pi)
    assert math.isclose(wrap_angle(-math.pi / 2 - 2 * math.pi), -math.pi / 2)
    assert abs(wrap_angle(math.pi - 1e-9) - (math.pi - 1e-9)) < 1e-12
    assert sinc(0.0) == 1.0 and math.isclose(sinc(1e-5), math.sin(1e-5) / 1e-5, rel_tol=1e-15)


#: Angles where (a + pi) % 2pi rounds up to 2pi (the guard's case), the boundaries and signed zeros.
WRAP_EDGES = [math.nextafter(-math.pi, -math.inf), -3 * math.pi - 1e-15, math.pi, -math.pi,
              3 * math.pi, math.nextafter(math.pi, 0.0), 0.0, -0.0, 1e-300, -1e-300]


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False) | st.sampled_from(WRAP_EDGES),
                min_size=1, max_size=40))
def test_wrap_angles_is_wrap_angle_element_wise(values):
    a = np.array(values)
    w = wrap_angles(a)
    assert w.shape == a.shape
    assert np.array_equal(w, [wrap_angle(v) for v in values])
    assert np.all((w >= -math.pi) & (w < math.pi))
    assert np.allclose(np.sin(w), np.sin(a), atol=1e-6) and np.allclose(np.cos(w), np.cos(a), atol=1e-6)


def test_wrap_guards_the_round_up_to_pi():
    edge = math.nextafter(-math.pi, -math.inf)
    assert (edge + math.pi) % (2 * math.pi) - math.pi == math.pi  # the unguarded formula lands on +pi
    assert wrap_angle(edge) == -math.pi
    assert wrap_angles(np.array([edge]))[0] == -math.pi


def test_wrap_angles_keeps_the_complex_step():
    a = np.array([4.0, -4.0, 0.5, 10.0 * math.pi])
    w = wrap_angles(a + 1j * np.array([1e-20, 2.0, -3.0, 0.0]))
    assert np.array_equal(w.real, wrap_angles(a))
    assert np.array_equal(w.imag, [1e-20, 2.0, -3.0, 0.0])
