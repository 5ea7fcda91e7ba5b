"""Every limit once: the views of one definition agree on random states.

The joint rows (:func:`planner.constraints.joint_range_rows`, ``joint_rate_rows``,
``joint_acc_rows``) are imposed symbolically by the NLP, evaluated on the plan checker's
samples and by the supervisor and the executor (:class:`planner.constraints.JointBox`), and
turned into the tick QP's box (:meth:`JointBox.tick_bounds`). The no-slip margin is one
function for CasADi and NumPy, and the NLP's two no-slip rows are its two sides.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.constraints import (
    JOINT_ACC_NAMES,
    JointBox,
    StageConstraints,
    joint_acc_rows,
    joint_acceleration_rows,
    joint_range_rows,
    joint_rate_rows,
    limits_vector,
)
from planner.model import statics as S
from planner.params import Bed, Limits
from runtime.supervisor import Supervisor

LIMITS = Limits(theta_rate=0.3, gamma_acc=5.0, theta_min=0.4)
BOX = JointBox(LIMITS)


def _symbolic_rows():
    q, qd, qa = ca.SX.sym("q", 4), ca.SX.sym("qd", 4), ca.SX.sym("qa", 4)
    lim = ca.SX.sym("lim", limits_vector(LIMITS).size)
    rows = joint_range_rows(q, lim) + joint_rate_rows(qd, lim) + joint_acc_rows(qa, lim)
    fn = ca.Function("rows", [q, qd, qa, lim], [ca.vertcat(*(e for _, e in rows))])
    return [n for n, _ in rows], fn


NAMES, SYMBOLIC = _symbolic_rows()


def _state(seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-0.5, 3.5, 4)
    qd = rng.normal(size=4) * np.r_[0.4, 0.4, 3.0, 3.0]
    qa = rng.normal(size=4) * np.r_[0.8, 0.8, 6.0, 6.0]
    return q, qd, qa


@settings(max_examples=200)
@given(seed=st.integers(0, 2**32 - 1))
def test_numeric_rows_are_the_symbolic_rows(seed):
    q, qd, qa = _state(seed)
    names, G = BOX.rows(q, qd, qa)
    ref = np.asarray(SYMBOLIC(q, qd, qa, limits_vector(LIMITS))).ravel()
    assert names == NAMES
    assert np.allclose(G.ravel(), ref, rtol=0, atol=1e-12)


def test_stage_rows_carry_the_same_joint_rows():
    """The NLP's stage rows name the joint range and speed rows exactly as the box does."""
    stage = StageConstraints(Bed())
    box_names, _ = BOX.rows(np.zeros(4), np.zeros(4))
    assert [n for n in stage.names if n.startswith(("theta_", "gamma_"))] == box_names
    assert list(JOINT_ACC_NAMES) == BOX.rows(qddot=np.zeros(4))[0]


@settings(max_examples=200)
@given(seed=st.integers(0, 2**32 - 1), dt=st.sampled_from([0.002, 0.01, 0.05]))
def test_tick_box_is_the_rows_over_one_tick(seed, dt):
    """A command inside the tick QP's box keeps every joint row <= 0 over the tick, one
    just outside breaks one (the rows are affine in the command)."""
    rng = np.random.default_rng(seed)
    q_prev = rng.uniform(LIMITS.theta_min + 0.05, LIMITS.theta_max - 0.05, 4)
    v_prev = rng.uniform(-0.9, 0.9, 4) * BOX.vmax
    lo, hi = BOX.tick_bounds(q_prev, v_prev, dt)
    assert np.all(lo <= hi)

    def worst(q):
        v = (q - q_prev) / dt
        return BOX.worst(q, v, (v - v_prev) / dt)[1]

    for w in rng.uniform(0, 1, (5, 4)):
        assert worst(lo + w * (hi - lo)) <= 1e-9
    j = int(rng.integers(4))
    for edge, sgn in ((hi, 1.0), (lo, -1.0)):
        q = lo + 0.5 * (hi - lo)
        q[j] = edge[j] + sgn * 1e-3 * dt
        assert worst(q) > 0


@settings(max_examples=100)
@given(seed=st.integers(0, 2**32 - 1))
def test_supervisor_and_executor_tests_are_the_rows(seed):
    q, qd, qa = _state(seed)
    sup = Supervisor(LIMITS)
    breach = sup.check(t=1.0, tracker_t=1.0, encoder_t=1.0, q_cmd=q, q_meas=q, margin=1.0,
                       pose_error=np.zeros(4), edge_distance=1.0)
    names, G = BOX.rows(q=q)
    assert (breach is not None) == bool(np.max(G) > sup.cfg.limit_tolerance)


@pytest.mark.parametrize("seed", range(20))
def test_one_margin_for_casadi_and_numpy(seed):
    rng = np.random.default_rng(seed)
    alpha, lr, mu = rng.uniform(0.3, 2.5), rng.normal() * 0.3, rng.uniform(0.05, 0.6)
    a, r, m = ca.SX.sym("a"), ca.SX.sym("r"), ca.SX.sym("m")
    fn = ca.Function("g", [a, r, m], [S.no_slip_margin_of(a, r, m)])
    assert float(fn(alpha, lr, mu)) == pytest.approx(float(S.no_slip_margin_of(alpha, lr, mu)), abs=1e-15)
    assert float(S.no_slip_margin_of(alpha, lr, mu)) == pytest.approx(mu * (np.pi - alpha) - abs(lr))


def test_interval_acceleration_rows_are_the_acc_rows():
    qa, qb, h = np.array([0.1, -0.2, 1.0, 2.0]), np.array([0.3, -0.1, -2.0, 2.5]), 0.07
    lim = limits_vector(LIMITS)
    g = np.asarray(joint_acceleration_rows(ca.DM(qa), ca.DM(qb), h, lim)).ravel()
    assert np.allclose(g, BOX.rows(qddot=(qb - qa) / h)[1].ravel(), atol=1e-12)
