"""The baselines beside the article's blocks: the momentum residual against its closed form, the
strategy names and how they meet --pattern, and each baseline's detection and reaction on the clamp."""

import numpy as np
import pytest

from crane_hil.config import load_config
from crane_hil.control.residual import MomentumResidual
from crane_hil.control.strategies import STRATEGIES, resolve_strategy
from crane_hil.errors import ConfigError
from crane_hil.runtime.experiment import ClampExperiment
from crane_hil.runtime.session import sim_session

DT = 0.002


# a free body per joint (M = diag(M_FREE), no Coriolis, no gravity) at rest, driven by the
# controller's torque TAU and an external torque TAU_EXT; the residual's gain K_O
GAIN, M_FREE = 50.0, np.array([0.5, 1.0, 2.0, 0.1, 0.3, 0.7, 0.05])
TAU_EXT = np.array([1.0, -2.0, 0.5, 0.0, 3.0, -0.1, 0.2])
TAU = np.array([0.3, 0.0, -1.0, 2.0, 0.0, 0.5, -0.2])


def _free_bodies_at_rest() -> tuple[MomentumResidual, np.ndarray]:
    residual = MomentumResidual(GAIN, DT)
    dq = np.zeros(7)
    residual.reset(M_FREE * dq)
    return residual, dq


def test_residual_is_the_sampled_first_order_lag_of_the_external_torque():
    # r[k] = tau_ext (1 - (1 - K dt)^k) exactly, whatever tau is
    gain, m, tau_ext, tau = GAIN, M_FREE, TAU_EXT, TAU
    residual, dq = _free_bodies_at_rest()
    zeros = np.zeros((7, 7))
    for k in range(200):
        r = residual.step(np.diag(m), zeros, np.zeros(7), dq)
        np.testing.assert_allclose(r, tau_ext * (1.0 - (1.0 - gain * DT) ** k), atol=1e-12)
        residual.held(tau)
        dq = dq + (tau + tau_ext) / m * DT
    assert np.allclose(r, tau_ext, rtol=1e-6)


def test_residual_over_a_skipped_interval_integrates_what_was_held():
    # the same free bodies; every 10th step comes 3 periods late (2 skipped deadlines). With the
    # real intervals passed, r stays the lag of tau_ext and settles on it; integrating the held
    # terms over one nominal period instead would read the missed momentum as an external torque
    m, tau_ext, tau = M_FREE, TAU_EXT, TAU
    residual, dq = _free_bodies_at_rest()
    zeros = np.zeros((7, 7))
    interval = DT
    for k in range(400):
        r = residual.step(np.diag(m), zeros, np.zeros(7), dq, interval)
        residual.held(tau)
        interval = 3 * DT if k % 10 == 9 else DT
        dq = dq + (tau + tau_ext) / m * interval
    np.testing.assert_allclose(r, tau_ext, atol=0.05)


def test_residual_gain_outside_its_stable_range_is_refused():
    with pytest.raises(ValueError, match="residual gain"):
        MomentumResidual(1000.0, DT)
    with pytest.raises(ConfigError, match="baseline.residual_gain"):
        load_config(env={}, overrides={"control.strategy": "residual-stop", "baseline.residual_gain": 1000.0})


def test_strategies_name_their_pattern_and_auto_follows_the_pattern():
    assert {name: s.pattern for name, s in STRATEGIES.items()} == {
        "pattern-I": "I",
        "pattern-II": "II",
        "none": "II",
        "article": "III",
        "article+cap": "III",
        "residual-stop": "II",
        "residual-reflex": "II",
        "force-stop": "II",
    }
    assert [resolve_strategy("auto", p).name for p in ("I", "II", "III")] == [
        "pattern-I",
        "pattern-II",
        "article+cap",
    ]
    assert not STRATEGIES["article"].force_cap and STRATEGIES["article+cap"].force_cap


def test_controller_sets_the_pattern_and_a_conflict_is_an_error(tmp_path):
    assert load_config(env={}, overrides={"control.strategy": "none"}).control.pattern == "II"
    assert (
        load_config(
            env={}, overrides={"control.strategy": "pattern-II", "control.pattern": "II"}
        ).control.pattern
        == "II"
    )
    with pytest.raises(ConfigError, match='control.strategy = "article".*control.pattern = "II"'):
        load_config(env={}, overrides={"control.strategy": "article", "control.pattern": "II"})
    # a higher layer wins: the command line's pattern over the file's strategy, and the reverse
    path = tmp_path / "c.toml"
    path.write_text('[control]\nstrategy = "residual-stop"\n')
    config = load_config(path, env={}, overrides={"control.pattern": "III"})
    assert (config.control.pattern, config.control.strategy) == ("III", "auto")
    path.write_text('[control]\npattern = "I"\n')
    config = load_config(path, env={}, overrides={"control.strategy": "article"})
    assert (config.control.pattern, config.control.strategy) == ("III", "article")


def _clamp(strategy: str, duration: float = 4.0) -> tuple[ClampExperiment, dict[str, np.ndarray]]:
    """The clamp on the article's dummy (0.7 N/mm, 0.25 m/s): contact at ~2.58 s."""
    overrides = {"control.strategy": strategy, "experiment.duration": duration}
    config = load_config(env={}, overrides=overrides)
    session = sim_session(config)
    experiment = ClampExperiment(session, duration)
    trace: dict[str, list] = {"t": [], "F": [], "z": [], "z_rsp": [], "active": []}
    step = experiment.controller.step

    def recording_step(terms, dq, command, q=None, f_measured=None, dt=None):
        out = step(terms, dq, command, q=q, f_measured=f_measured, dt=dt)
        trace["t"].append(session.clock.now())
        trace["F"].append(np.linalg.norm(f_measured) if f_measured is not None else 0.0)
        trace["z"].append(out.x[2])
        trace["z_rsp"].append(out.x_rsp[2])
        trace["active"].append(out.reshaping_active)
        return out

    experiment.controller.step = recording_step
    experiment.run()
    return experiment, {k: np.asarray(v) for k, v in trace.items()}


def _contact_time(trace: dict[str, np.ndarray]) -> float:
    return float(trace["t"][np.argmax(trace["F"] > 0.2)])


@pytest.mark.parametrize("strategy", ["residual-stop", "residual-reflex"])
def test_residual_detects_the_clamp_within_its_time_constant(strategy):
    experiment, trace = _clamp(strategy)
    detected = float(trace["t"][np.argmax(trace["active"])])
    assert experiment.controller.reaction.detected
    # 0.6 N*m on J2 is ~2 N at the tool, reached 3 mm (12 ms at 0.25 m/s) into the 0.7 N/mm dummy;
    # the residual lags by about its time constant 1/K_O = 20 ms
    assert 0.0 < detected - _contact_time(trace) < 0.012 + 0.03
    assert not trace["active"][trace["t"] < 2.5].any()  # no false trip in the contact-free approach


def test_residual_stop_holds_the_hand_clamped():
    experiment, trace = _clamp("residual-stop")
    late = trace["t"] > trace["t"][-1] - 1.0
    assert np.ptp(trace["z"][late]) < 1.0e-3  # held still (one encoder count is ~0.5 mm at the tool)
    assert trace["F"][late].min() > 1.0  # and still pressing: a stop keeps the hand clamped
    assert trace["z_rsp"][late].min() < 0.070  # held below the dummy's surface


def test_residual_reflex_retreats_and_releases():
    experiment, trace = _clamp("residual-reflex")
    late = trace["t"] > trace["t"][-1] - 0.5
    assert trace["F"][late].max() < 0.2  # released
    detected = np.argmax(trace["active"])
    # 30 mm along the estimated contact force: mostly up, a little sideways
    assert 0.025 < trace["z_rsp"][-1] - trace["z"][detected] <= 0.03 + 1e-9


def test_force_stop_holds_once_the_sensor_passes_its_threshold():
    experiment, trace = _clamp("force-stop")
    detected = int(np.argmax(trace["active"]))
    assert trace["F"][detected] > 5.0 and trace["F"][detected - 1] <= 5.0
    late = trace["t"] > trace["t"][-1] - 1.0
    assert np.ptp(trace["z"][late]) < 1.0e-3  # held still (one encoder count is ~0.5 mm at the tool)
    assert trace["F"][late].min() > 1.0  # the hand stays clamped


def test_run_refuses_a_pattern_and_a_controller_that_disagree(tmp_path):
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "crane_hil", "run", "--sim", "--pattern", "II", "--controller", "article"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1
    assert 'control.strategy = "article" runs control.pattern = "III"' in done.stderr
    assert not (tmp_path / "runs").exists()
