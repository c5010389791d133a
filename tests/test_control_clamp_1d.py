"""The clamping experiment in a 1-D stand-in model (SPEC §2), through the real SafetyController.

Stand-ins: J = [I6 | 0] (6x7), M = diag(0.8 kg x3, 0.01 kg m^2 x4), no gravity or Coriolis, so
ΣM̂ = diag(0.8, 0.8, 0.8, 0.01, 0.01, 0.01) and the task coordinates are the joint coordinates. A
0.7 N/mm dummy with its surface at z = 70 mm; Table 2 gains; 2 ms control period, the plant stepped
at 1 ms with the torque held; the command presses from 159.42 mm to 60 mm (SPEC §4).
"""

import numpy as np
import pinocchio as pin
import pytest

from crane_hil.config import load_config
from crane_hil.control.trajectory import ClampTrajectory
from crane_hil.model.terms import RobotTerms
from crane_hil.runtime.experiment import safety_controller

DT, SUBSTEPS, DURATION = 0.002, 2, 8.0
STIFFNESS, SURFACE = 700.0, 0.070
START = np.array([0.32043, 0.0, 0.15942])
DOWN = np.diag([1.0, -1.0, -1.0])
MASS = np.diag([0.8, 0.8, 0.8, 0.01, 0.01, 0.01, 0.01])
JACOBIAN = np.hstack([np.eye(6), np.zeros((6, 1))])
ZEROS77, ZEROS7 = np.zeros((7, 7)), np.zeros(7)


def terms_at(q: np.ndarray) -> RobotTerms:
    return RobotTerms(START + q[:3], pin.exp3(q[3:6]) @ DOWN, JACOBIAN, MASS, ZEROS77, ZEROS7)


def run(pattern: str, stop: str = "force-gate", law: str = "article") -> dict[str, np.ndarray]:
    config = load_config(env={}, overrides={"control.pattern": pattern, "reshaping.stop": stop,
                                            "reshaping.law": law, "loop.period": DT})
    controller = safety_controller(config)
    trajectory = ClampTrajectory(START, DOWN, 2.2, 0.25, 0.060, 5.0)
    q, dq = np.zeros(7), np.zeros(7)
    controller.reset(terms_at(q), dq)
    h = DT / SUBSTEPS
    mass_inv = np.linalg.inv(MASS)
    impulse, force = 0.0, 0.0
    log: dict[str, list] = {k: [] for k in ("t", "z", "z_rsp", "force", "impulse", "l_hat", "e")}
    for k in range(int(round(DURATION / DT))):
        out = controller.step(terms_at(q), dq, trajectory.sample(k * DT))
        for _ in range(SUBSTEPS):
            z = START[2] + q[2]
            force = -STIFFNESS * (SURFACE - z) if z < SURFACE else 0.0  # robot on dummy, N
            external = np.zeros(7)
            external[2] = force
            dq = dq + h * (mass_inv @ (out.tau - external))
            q = q + h * dq
            impulse += force * h
        for key, value in (("t", k * DT), ("z", out.x[2]), ("z_rsp", out.x_rsp[2]),
                           ("force", force), ("impulse", impulse), ("l_hat", out.L_hat[2]),
                           ("e", out.e[2])):
            log[key].append(value)
    return {key: np.array(values) for key, values in log.items()}


@pytest.fixture(scope="module")
def runs() -> dict[str, dict[str, np.ndarray]]:
    return {"I": run("I"), "II": run("II"), "literal": run("III", "literal"),
            "gate": run("III", "force-gate"), "budget": run("III", law="budget")}


def test_pattern_one_steady_state_error_3_mm_at_4_9_newton(runs):
    r = runs["I"]
    assert r["e"][-1] == pytest.approx(-0.0030, abs=0.0003)  # e = x_rsp - x: the TCP sits above
    assert -r["force"][-1] == pytest.approx(4.9, abs=0.3)
    # the observer runs in pattern I too: its estimate follows the measured impulse
    assert r["l_hat"][-1] == pytest.approx(r["impulse"][-1], rel=0.01)


def test_pattern_two_suppresses_the_error(runs):
    r = runs["II"]
    assert abs(r["e"][-1]) < 0.0002
    assert -r["force"][-1] == pytest.approx(7.0, abs=0.3)


def test_literal_reshaping_runs_away(runs):
    r = runs["literal"]
    assert -r["impulse"][-1] == pytest.approx(10.2, abs=0.1)
    assert r["force"][-1] == 0.0
    last = r["t"] >= DURATION - 2.0
    climb = np.diff(r["z_rsp"][last])
    assert np.all(climb > 0) and climb.sum() > 0.3  # still climbing, > 15 cm/s, at the end


def test_force_gate_reshaping_settles(runs):
    r = runs["gate"]
    last = r["t"] >= DURATION - 2.0
    assert np.ptp(r["z_rsp"][last]) < 0.001 and np.ptp(r["z"][last]) < 0.001
    assert np.all(r["force"][last] == 0.0)
    assert np.max(-r["impulse"]) <= 10.5
    assert r["z_rsp"][-1] > SURFACE
    # the limit is reached at about 4 s (article, hardware: 4.4 s)
    crossing = r["t"][np.argmax(-r["l_hat"] > 10.0)]
    assert crossing == pytest.approx(4.0, abs=0.2)


def test_budget_law_releases_below_the_limit_and_settles(runs):
    """The budget law (no sensor in this model: the estimate alone) judges L̂ + 0.05 s·F̂, so it
    acts 0.05 s x 7 N = 0.35 N*s before the article's law and holds the impulse under L_index."""
    r, article = runs["budget"], runs["gate"]
    last = r["t"] >= DURATION - 2.0
    assert np.max(-r["impulse"]) < 10.0
    assert np.max(-r["impulse"]) == pytest.approx(np.max(-article["impulse"]), rel=0.06)
    assert np.all(r["force"][last] == 0.0)
    assert np.ptp(r["z_rsp"][last]) < 0.001 and r["z_rsp"][-1] > SURFACE
    def retreat_starts(run):  # after the descent (2.2 s + ~0.4 s) the command sits at 60 mm
        late = run["t"] > 3.0
        return run["t"][late][np.argmax(run["z_rsp"][late] > 0.0601)]

    first, first_article = retreat_starts(r), retreat_starts(article)
    assert 0.0 < first_article - first < 0.2
    assert first > 3.5
