"""Benchmark of the simulated experiment, with floors measured in the same run.

Prints:
* the simulation's speed as a ratio to real time at the default period (aim: >= 10x), with and
  without the MCAP recorder;
* the median and p99 tick compute time of the loop against the bare Pinocchio calls one tick needs
  (``RobotModel.terms``: one pass of kinematics, Jacobian, M, C, g), measured on the same postures
  in the same process, as a ratio;
* the bare MuJoCo physics cost of one tick (two 1 ms steps) for reference.

Run: ``.venv/bin/python tools/bench_sim.py [--duration 8]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from crane_hil.config import load_config
from crane_hil.config.schema import start_posture_rad as start_posture
from crane_hil.recording.log import Recorder
from crane_hil.runtime.experiment import ClampExperiment
from crane_hil.runtime.session import sim_session


def run_once(duration: float, record: bool) -> tuple[float, dict]:
    cfg = load_config(None, overrides={"experiment.duration": duration})
    session = sim_session(cfg)
    with tempfile.TemporaryDirectory() as tmp:
        meta = {"backend": "sim", "period": cfg.loop.period}
        rec = Recorder(Path(tmp) / "bench.mcap", meta=meta) if record else None
        session.recorder = rec
        wall = time.perf_counter()
        experiment = ClampExperiment(session, duration)
        experiment.run()
        wall = time.perf_counter() - wall
        if rec is not None:
            rec.close()
    return wall, experiment.result.loop_stats


def pinocchio_floor(n: int = 4000) -> np.ndarray:
    """Seconds per call of the bare Pinocchio work one tick needs (no Python wrapping)."""
    cfg = load_config(None)
    session = sim_session(cfg)
    model = session.model
    pm, pd = model.model, model.data
    frame = model.tcp_frame_id
    rng = np.random.default_rng(0)
    q0 = start_posture(cfg)
    qs = q0 + rng.normal(0, 0.05, (n, 7))
    dqs = rng.normal(0, 0.2, (n, 7))
    times = np.empty(n)
    for i in range(n):
        start = time.perf_counter()
        pin.computeAllTerms(pm, pd, qs[i], dqs[i])
        pin.computeCoriolisMatrix(pm, pd, qs[i], dqs[i])
        pin.updateFramePlacement(pm, pd, frame)
        pin.getFrameJacobian(pm, pd, frame, pin.LOCAL_WORLD_ALIGNED)
        times[i] = time.perf_counter() - start
    return times


def terms_cost(n: int = 4000) -> np.ndarray:
    cfg = load_config(None)
    session = sim_session(cfg)
    rng = np.random.default_rng(0)
    q0 = start_posture(cfg)
    qs = q0 + rng.normal(0, 0.05, (n, 7))
    dqs = rng.normal(0, 0.2, (n, 7))
    times = np.empty(n)
    for i in range(n):
        start = time.perf_counter()
        session.model.terms(qs[i], dqs[i])
        times[i] = time.perf_counter() - start
    return times


def physics_cost(n: int = 2000) -> np.ndarray:
    cfg = load_config(None)
    session = sim_session(cfg)
    plant = session.plant
    times = np.empty(n)
    for i in range(n):
        start = time.perf_counter()
        plant.advance_to(plant.time + cfg.loop.period)
        times[i] = time.perf_counter() - start
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=8.0)
    args = parser.parse_args()
    floor = pinocchio_floor()
    terms = terms_cost()
    physics = physics_cost()
    wall_bare, stats_bare = run_once(args.duration, record=False)
    wall_rec, stats_rec = run_once(args.duration, record=True)
    f_med, f_p99 = np.median(floor) * 1e3, np.percentile(floor, 99) * 1e3
    print(f"simulated {args.duration:.1f} s at period {stats_bare['period_s'] * 1e3:.1f} ms")
    print(f"  real-time ratio, no recorder : {args.duration / wall_bare:6.1f} x "
          f"({wall_bare:.2f} s wall)")
    print(f"  real-time ratio, recording   : {args.duration / wall_rec:6.1f} x "
          f"({wall_rec:.2f} s wall)   aim >= 10 x")
    print("tick compute (loop, recording)  median {:.3f} ms  p99 {:.3f} ms".format(
        stats_rec["compute_median_ms"], stats_rec["compute_p99_ms"]))
    print(f"bare Pinocchio calls per tick   median {f_med:.3f} ms  p99 {f_p99:.3f} ms")
    t_med, t_p99 = np.median(terms) * 1e3, np.percentile(terms, 99) * 1e3
    print(f"RobotModel.terms per tick       median {t_med:.3f} ms  p99 {t_p99:.3f} ms")
    print(f"physics per tick (2 x 1 ms)     median {np.median(physics) * 1e3:.3f} ms")
    print("ratio tick / bare Pinocchio     median {:.1f}  p99 {:.1f}".format(
        stats_rec["compute_median_ms"] / f_med, stats_rec["compute_p99_ms"] / f_p99))
    print(f"ratio terms / bare Pinocchio    median {t_med / f_med:.2f}")


if __name__ == "__main__":
    main()
