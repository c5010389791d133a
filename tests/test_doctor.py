"""`crane-hil doctor`: the verdict's logic on given measurements, the JSON a user gets, bad input.
Nothing here depends on whether this host is fit."""

import json
import subprocess
import sys

import pytest

from crane_hil.cli.doctor_cmd import MAX_LIMIT_S, P99_LIMIT_S, cpu_list, lateness_us, verdict

CLI = [sys.executable, "-m", "crane_hil"]
QUIET = {"p50": 5.0, "p99": 40.0, "p999": 300.0, "max": 900.0}
KERNEL = {"preempt_rt": False, "isolated_cpus": "", "cpus": 2}


def test_a_host_with_short_tails_is_fit():
    fit, reasons, advice = verdict(QUIET, QUIET, None, KERNEL, None)
    assert fit and "a 2 ms loop holds" in reasons[0]
    assert any("PREEMPT_RT" in a for a in advice) and any("isolcpus" in a for a in advice)


def test_the_real_time_figures_decide_when_they_were_obtained():
    noisy = {"p50": 90.0, "p99": 7600.0, "p999": 35000.0, "max": 90000.0}
    assert verdict(noisy, QUIET, None, KERNEL, None)[0]
    fit, reasons, advice = verdict(noisy, None, "not permitted", KERNEL, None)
    assert not fit
    assert any("p99 lateness 7.60 ms" in r for r in reasons)
    assert any("worst lateness 90.0 ms" in r for r in reasons)
    assert any("SCHED_FIFO not permitted" in a for a in advice)


@pytest.mark.parametrize(
    "figures, fit",
    [
        ({"p50": 1.0, "p99": P99_LIMIT_S * 1e6, "p999": 10.0, "max": 10.0}, True),
        ({"p50": 1.0, "p99": P99_LIMIT_S * 1e6 + 1, "p999": 10.0, "max": 10.0}, False),
        ({"p50": 1.0, "p99": 10.0, "p999": 10.0, "max": MAX_LIMIT_S * 1e6}, True),
        ({"p50": 1.0, "p99": 10.0, "p999": 10.0, "max": MAX_LIMIT_S * 1e6 + 1}, False),
    ],
)
def test_the_limits_come_from_the_timing_policy(figures, fit):
    # p99 at most half a period; the worst freeze below max_state_age (80 ms) less two periods
    assert pytest.approx(0.076) == MAX_LIMIT_S and pytest.approx(0.001) == P99_LIMIT_S
    assert verdict(QUIET, figures, None, KERNEL, None)[0] is fit


def test_a_slow_usb_latency_timer_is_not_fit():
    fit, reasons, advice = verdict(QUIET, QUIET, None, {**KERNEL, "preempt_rt": True}, 16)
    assert not fit and any("latency timer 16 ms" in r for r in reasons)
    assert any("latency_timer" in a for a in advice)
    assert verdict(QUIET, QUIET, None, KERNEL, 1)[0]


def test_an_isolated_loop_cpu_is_told_of_the_spinning_wait():
    isolated = {**KERNEL, "isolated_cpus": "1", "loop_cpu": 1, "loop_cpu_isolated": True}
    advice = verdict(QUIET, QUIET, None, isolated, None)[2]
    assert any("CPU 1, where the run pins its loop, is isolated" in a and "--bus-wait spin" in a
               for a in advice)
    assert not any("isolcpus" in a for a in advice)
    assert not any("--bus-wait" in a for a in verdict(QUIET, QUIET, None, KERNEL, None)[2])


@pytest.mark.parametrize(("text", "cpus"), [("", set()), ("3", {3}), ("2-3,5", {2, 3, 5}),
                                             ("0-1,\n", {0, 1}), ("garbage", set())])
def test_kernel_cpu_lists(text, cpus):
    assert cpu_list(text) == cpus


def test_lateness_percentiles_in_microseconds():
    import numpy as np

    late = np.concatenate([np.full(998, 10e-6), [5e-3, 40e-3]])
    figures = lateness_us(late)
    assert figures["p50"] == 10.0 and figures["max"] == 40000.0
    assert figures["p50"] <= figures["p99"] <= figures["p999"] <= figures["max"]


def test_json_is_one_object_and_the_exit_code_follows_the_verdict(tmp_path):
    done = subprocess.run(
        CLI + ["doctor", "--seconds", "0.4", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert done.returncode in (0, 1), done.stderr
    result = json.loads(done.stdout)
    assert set(result["lateness_us"]) == {"p50", "p99", "p999", "max"}
    assert result["verdict"] in ("fit", "not fit")
    assert done.returncode == (0 if result["verdict"] == "fit" else 1)
    assert result["lateness_normal_us"]["max"] >= result["lateness_normal_us"]["p50"] >= 0
    assert result["reasons"] and isinstance(result["advice"], list)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--seconds", "0"], "--seconds must be >= 0.4 and <= 3600"),
        (["--seconds", "-3"], "--seconds must be >= 0.4 and <= 3600"),
        # too short to measure a tick: all figures 0.0 us and "verdict: fit"
        (["--seconds", "1e-9"], "--seconds must be >= 0.4 and <= 3600 (at least 100 ticks"),
        (["--seconds", "0.001"], "--seconds must be >= 0.4 and <= 3600 (at least 100 ticks"),
        (["--seconds", "nan"], "--seconds must be >= 0.4"),
        (["--seconds", "soon"], "invalid float value"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, message):
    done = subprocess.run(CLI + ["doctor", *args], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_a_port_that_is_not_there_is_a_device_error_exit_1():
    done = subprocess.run(CLI + ["doctor", "--port", "/dev/no-such-u2d2", "--seconds", "0.4"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1  # was 2, as for bad input
    assert "--port /dev/no-such-u2d2: no such device" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
