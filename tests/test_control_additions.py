"""The documented additions to the article's blocks: retreat speed cap, force cap, joint-impulse form."""

import numpy as np
import pytest

from crane_hil.control.controller import MomentumController
from crane_hil.control.opspace import operational_space
from crane_hil.control.reshaping import MotionReshaper

DT = 0.002
INV_MASS = np.diag([1 / 0.7] * 3 + [50.0] * 3)  # ΣM̂_inv of a 0.7 kg TCP


def push_down(l_hat_z: float, f_hat_z: float) -> tuple[np.ndarray, np.ndarray]:
    l_hat, f_hat = np.zeros(6), np.zeros(6)
    l_hat[2], f_hat[2] = l_hat_z, f_hat_z
    return l_hat, f_hat


def test_retreat_speed_is_capped_relative_to_the_command():
    reshaper = MotionReshaper(10.0, DT, max_speed=0.25)
    l_hat, f_hat = push_down(-12.0, -5.0)  # 2 N*s over the limit: uncapped 2.9 m/s
    for _ in range(200):  # let the 5 Hz gate filter open
        step = reshaper.step(l_hat, f_hat, INV_MASS)
    assert step.active[2]
    assert np.linalg.norm(step.velocity[:3]) == pytest.approx(0.25)
    assert step.velocity[2] < 0  # offset grows negative along z: x_rsp = x_cmd - offset moves up
    descending = np.zeros(6)
    descending[2] = -0.25
    step = reshaper.step(l_hat, f_hat, INV_MASS, command_velocity=descending)
    # during the approach the offset may also cancel the command's own speed
    assert np.linalg.norm(step.velocity[:3]) == pytest.approx(0.50)


def test_uncapped_reshaping_is_the_article_law():
    reshaper = MotionReshaper(10.0, DT)  # max_speed = inf
    l_hat, f_hat = push_down(-10.5, -5.0)
    for _ in range(200):
        step = reshaper.step(l_hat, f_hat, INV_MASS)
    assert step.velocity[2] == pytest.approx(-0.5 / 0.7)  # ΣM̂_inv · L_adj [17]


def test_force_cap_retreats_below_the_momentum_limit_and_releases_the_latch():
    reshaper = MotionReshaper(10.0, DT, max_speed=0.25)
    l_hat, f_hat = push_down(-0.3, -4.0)  # far below L_index
    over = np.array([False, False, True, False, False, False])
    step = reshaper.step(l_hat, f_hat, INV_MASS, force_over_cap=over)
    assert step.active[2] and step.gate[2]  # acts at once, this tick
    assert step.l_adj[2] == pytest.approx(-0.3)  # threshold lowered to zero
    # the force drops below the cap but still pushes: the retreat goes on
    step = reshaper.step(l_hat, f_hat, INV_MASS, force_over_cap=~over & over)
    assert step.active[2]
    # the contact stops pushing: the gate closes and L_index applies again
    for _ in range(400):
        step = reshaper.step(*push_down(-0.3, 0.5), INV_MASS)
    assert not step.gate[2] and not step.active[2]
    step = reshaper.step(*push_down(-0.3, -4.0), INV_MASS)
    assert not step.active[2]  # 0.3 N*s is under L_index again


def test_joint_impulse_form_drops_the_jdot_term_of_a_constant_estimate():
    """With L̂ constant and J changing, the literal form puts J̇ᵀL̂ into the torque; the joint-impulse
    form carries only Jᵀ ΔL̂, which is zero."""
    rng = np.random.default_rng(1)
    mass = np.eye(7) * 0.1
    j0 = rng.normal(size=(6, 7))
    j1 = j0 + 1e-3 * rng.normal(size=(6, 7))
    l_hat = np.array([0.0, 0.0, -25.0, 0.0, 0.0, 0.0])
    zeros6, zeros7 = np.zeros(6), np.zeros(7)
    out = {}
    for form in ("literal", "joint-impulse"):
        ctrl = MomentumController(np.zeros(6), np.zeros(6), DT, external_momentum=form)
        ctrl.reset(zeros6, joint_momentum=zeros7)
        ctrl.step(
            zeros6,
            zeros6,
            zeros6,
            operational_space(j0, mass, 0.01),
            j0,
            np.zeros((7, 7)),
            zeros7,
            zeros7,
            l_hat,
        )
        out[form] = ctrl.step(
            zeros6,
            zeros6,
            zeros6,
            operational_space(j1, mass, 0.01),
            j1,
            np.zeros((7, 7)),
            zeros7,
            zeros7,
            l_hat,
        ).tau
    assert out["literal"] == pytest.approx((j1 - j0).T @ l_hat / DT)
    assert np.abs(out["joint-impulse"]).max() < 1e-12


def test_unknown_external_momentum_form_is_refused():
    with pytest.raises(ValueError, match="joint-impulse"):
        MomentumController(np.zeros(6), np.zeros(6), DT, external_momentum="other")
