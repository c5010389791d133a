"""Benchmark of the simulated experiment against a floor measured in the same run.

The floor is the bare library work one tick cannot avoid: Pinocchio's computeAllTerms, the TCP
frame Jacobian and the Coriolis matrix on ``sim/crane_x7.xml``, plus two 1 ms MuJoCo steps of
``sim/clamp_scene.xml`` (one 2 ms period), timed per tick on the same postures, no Python around
them. Prints, from one run:

* tick compute (the loop's own measure: read -> model -> control -> supervisor -> write ->
  record), median and p99, and their ratio to the floor's median and p99. The simulated run is
  deterministic, so tick k does the same work in every repeat: each tick's figure is its best
  over the ``--repeat`` runs, and the floor's each posture's best over as many passes (a shared
  machine only ever adds time to a tick; the best of a few is what the code costs);
* the real-time factor (simulated s per wall s) with and without the recorder, the recorder's
  file closed and its summary computed from memory inside the wall time. With the recorder two
  ways: its rows encoded by a writer process on the other core (what ``run --sim`` does), and in
  the run's own process in batches (what a run with a live view, or a sweep's cell, does);
* the targets of issue #12 next to each figure.

Run: ``.venv/bin/python tools/bench_sim.py [--duration 8] [--repeat 3]`` (the best of
``--repeat`` runs for the real-time factor: a shared machine only ever slows a run down).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from crane_hil.config import load_config
from crane_hil.config.schema import start_posture_rad
from crane_hil.recording.log import Recorder
from crane_hil.recording.summary import summarize_recorder
from crane_hil.resources import data_file
from crane_hil.runtime.experiment import ClampExperiment
from crane_hil.runtime.session import sim_session


def run_once(duration: float, record: str | None) -> tuple[float, np.ndarray]:
    """Wall seconds of one run of ``duration`` simulated seconds, and its ticks' compute (s).

    record: None (no recorder), "process" (a writer process) or "inline" (encoded in batches here).
    """
    cfg = load_config(None, overrides={"experiment.duration": duration})
    session = sim_session(cfg)
    with tempfile.TemporaryDirectory() as tmp:
        wall = time.perf_counter()
        recorder = None
        if record:
            meta = {"backend": "sim", "period": cfg.loop.period}
            recorder = Recorder(Path(tmp) / "bench.mcap", meta=meta, writer_process=record == "process")
        session.recorder = recorder
        experiment = ClampExperiment(session, duration)
        experiment.run()
        if recorder is not None:
            recorder.close()
            summarize_recorder(recorder)
        wall = time.perf_counter() - wall
    return wall, experiment.result.compute_s


def floor_per_tick(repeat: int, n: int = 4000) -> np.ndarray:
    """Seconds per tick of the bare library calls, each posture's best of ``repeat`` passes (see
    the module docstring)."""
    model = pin.buildModelFromMJCF(str(data_file("sim", "crane_x7.xml")))
    data = model.createData()
    frame = model.getFrameId("tcp")
    scene = mujoco.MjModel.from_xml_path(str(data_file("sim", "clamp_scene.xml")))
    scene.opt.timestep = 0.001
    sim = mujoco.MjData(scene)
    mujoco.mj_forward(scene, sim)
    rng = np.random.default_rng(0)
    qs = start_posture_rad(load_config(None)) + rng.normal(0, 0.05, (n, 7))
    dqs = rng.normal(0, 0.2, (n, 7))
    times = np.full(n, np.inf)
    for _ in range(repeat):
        for i in range(n):
            q, dq = qs[i], dqs[i]
            start = time.perf_counter()
            pin.computeAllTerms(model, data, q, dq)
            pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)
            pin.computeCoriolisMatrix(model, data, q, dq)
            mujoco.mj_step(scene, sim)
            mujoco.mj_step(scene, sim)
            times[i] = min(times[i], time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=8.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    floor = floor_per_tick(args.repeat)
    bare, recorded, inline = [], [], []
    for _ in range(args.repeat):  # interleaved: a change of the host's speed touches all three
        bare.append(run_once(args.duration, record=None))
        recorded.append(run_once(args.duration, record="process"))
        inline.append(run_once(args.duration, record="inline"))
    wall_bare = min(wall for wall, _ in bare)
    wall_rec = min(wall for wall, _ in recorded)
    wall_inline = min(wall for wall, _ in inline)
    ticks = np.min(np.stack([compute for _, compute in recorded]), axis=0)  # each tick's best
    median, p99 = float(np.median(ticks)), float(np.percentile(ticks, 99))
    f_med, f_p99 = float(np.median(floor)), float(np.percentile(floor, 99))
    us = 1e6
    period_ms = load_config(None).loop.period * 1e3
    print(f"simulated {args.duration:.1f} s at period {period_ms:.1f} ms, best of {args.repeat}")
    print(
        f"  real-time factor, recording    {args.duration / wall_rec:6.1f} x  ({wall_rec:.2f} s wall)"
        "   target >= 10 x, aim 20 x  (writer process, as run --sim)"
    )
    print(
        f"  real-time factor, recording    {args.duration / wall_inline:6.1f} x  ({wall_inline:.2f} s wall)"
        "   encoded in the run's process"
    )
    print(f"  real-time factor, no recorder  {args.duration / wall_bare:6.1f} x  ({wall_bare:.2f} s wall)")
    print(
        f"tick compute, recording          median {median * us:6.0f} us   p99 {p99 * us:6.0f} us"
        "   target <= 150 / 400 us, aim 100 us"
    )
    print(f"floor (pinocchio + 2 mj_step)    median {f_med * us:6.0f} us   p99 {f_p99 * us:6.0f} us")
    print(
        f"ratio tick / floor               median {median / f_med:6.1f}      p99 {p99 / f_p99:6.1f}"
        "   aim <= 4"
    )


if __name__ == "__main__":
    main()
