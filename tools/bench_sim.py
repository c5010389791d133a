"""Benchmark of the simulated experiment against a floor measured in the same run.

The floor is the bare library work one tick cannot avoid: Pinocchio's computeAllTerms, the TCP
frame Jacobian and the Coriolis matrix on ``sim/crane_x7.xml``, plus two 1 ms MuJoCo steps of
``sim/clamp_scene.xml`` (one 2 ms period), timed per tick on the same postures, no Python around
them. The same calls are also timed along a run: on the states one simulated run passes through,
the scene's state set before each tick's steps (in contact MuJoCo's step has more to solve).
Prints, from one run:

* tick compute (the loop's own measure: read -> model -> control -> supervisor -> write ->
  record), median and p99, and their ratio to the floor's median and p99. The simulated run is
  deterministic, so tick k does the same work in every repeat: each tick's figure is its best
  over the ``--repeat`` runs, and the floor's each posture's best over as many passes (a shared
  machine only ever adds time to a tick; the best of a few is what the code costs); against the
  floor along the run too. And the same
  ratio run by run: each recorded run's median tick against a floor pass timed just before and
  just after it, since the host's speed here changes within seconds;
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


#: the MuJoCo state a floor pass sets before each tick's steps (what mj_step integrates from)
STATE = mujoco.mjtState.mjSTATE_INTEGRATION


class Floor:
    """The bare library calls of one tick (see the module docstring), on fixed postures.

    :meth:`at_rest` is the floor issue #12 defines: postures near the start posture, the scene
    stepping on from rest. :meth:`along_run` times the same calls on the states a run passes
    through, tick by tick: in contact MuJoCo's step costs more (its constraint solver has work),
    so this is the floor of the run the tick figures come from.
    """

    def __init__(
        self, qs: np.ndarray, dqs: np.ndarray, scene: mujoco.MjModel, states: np.ndarray | None = None
    ) -> None:
        self.model = pin.buildModelFromMJCF(str(data_file("sim", "crane_x7.xml")))
        self.data = self.model.createData()
        self.frame = self.model.getFrameId("tcp")
        self.scene = scene
        self.sim = mujoco.MjData(scene)
        mujoco.mj_forward(scene, self.sim)
        self.qs, self.dqs = qs, dqs
        #: the scene's state before each tick's steps (None: the scene steps on from the last)
        self.states = states
        #: each posture's best over every pass so far, s
        self.best = np.full(len(qs), np.inf)

    @classmethod
    def at_rest(cls, n: int = 2000) -> Floor:
        scene = mujoco.MjModel.from_xml_path(str(data_file("sim", "clamp_scene.xml")))
        scene.opt.timestep = 0.001
        rng = np.random.default_rng(0)
        qs = start_posture_rad(load_config(None)) + rng.normal(0, 0.05, (n, 7))
        return cls(qs, rng.normal(0, 0.2, (n, 7)), scene)

    @classmethod
    def along_run(cls, duration: float) -> Floor:
        """From one untimed simulated run of ``duration`` s: the scene as the run configures it,
        its state before each tick's two steps, and the arm's q, dq there."""
        cfg = load_config(None, overrides={"experiment.duration": duration})
        session = sim_session(cfg)
        plant = session.plant
        model, data, advance = plant.model, plant.data, plant.advance_to
        size = mujoco.mj_stateSize(model, STATE)
        states, qs, dqs = [], [], []

        def advance_capturing(t: float) -> None:
            if data.time < t - 1e-12:  # a tick's steps follow (not the sensor's read after them)
                state = np.empty(size)
                mujoco.mj_getState(model, data, state, STATE)
                states.append(state)
                qs.append(plant.joint_positions())
                dqs.append(plant.joint_velocities())
            advance(t)

        plant.advance_to = advance_capturing  # this capture run only, over the method
        ClampExperiment(session, duration).run()
        return cls(np.array(qs), np.array(dqs), model, np.array(states))

    def one_pass(self) -> np.ndarray:
        """Seconds per tick of one pass over the postures (also kept in :attr:`best`)."""
        model, data, frame, scene, sim = self.model, self.data, self.frame, self.scene, self.sim
        states = self.states
        times = np.empty(len(self.qs))
        for i, (q, dq) in enumerate(zip(self.qs, self.dqs, strict=True)):
            if states is not None:
                mujoco.mj_setState(scene, sim, states[i], STATE)
            start = time.perf_counter()
            pin.computeAllTerms(model, data, q, dq)
            pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)
            pin.computeCoriolisMatrix(model, data, q, dq)
            mujoco.mj_step(scene, sim)
            mujoco.mj_step(scene, sim)
            times[i] = time.perf_counter() - start
        np.minimum(self.best, times, out=self.best)
        return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=8.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    floor = Floor.at_rest()
    floor.one_pass()  # warm-up
    along = Floor.along_run(args.duration)
    along.one_pass()
    bare, recorded, inline, ratios = [], [], [], []
    for _ in range(args.repeat):  # interleaved: a change of the host's speed touches all three
        bare.append(run_once(args.duration, record=None))
        before = floor.one_pass()
        recorded.append(run_once(args.duration, record="process"))
        after = floor.one_pass()
        # this run's ticks against the floor timed just before and just after it: the host's
        # speed here changes within seconds, and a floor from another moment moves the ratio
        ratios.append(np.median(recorded[-1][1]) / np.median(np.concatenate([before, after])))
        inline.append(run_once(args.duration, record="inline"))
        along.one_pass()
    wall_bare = min(wall for wall, _ in bare)
    wall_rec = min(wall for wall, _ in recorded)
    wall_inline = min(wall for wall, _ in inline)
    ticks = np.min(np.stack([compute for _, compute in recorded]), axis=0)  # each tick's best
    median, p99 = float(np.median(ticks)), float(np.percentile(ticks, 99))
    f_med, f_p99 = float(np.median(floor.best)), float(np.percentile(floor.best, 99))
    a_med, a_p99 = float(np.median(along.best)), float(np.percentile(along.best, 99))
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
        "   aim <= 4  (each tick's best / each posture's best)"
    )
    print(f"floor along the run's states     median {a_med * us:6.0f} us   p99 {a_p99 * us:6.0f} us")
    print(
        f"ratio tick / floor along the run median {median / a_med:6.1f}      p99 {p99 / a_p99:6.1f}"
        "   (the same calls on the states the run passes through: contact costs MuJoCo more)"
    )
    spread = ", ".join(f"{r:.1f}" for r in ratios)
    print(
        f"ratio tick / floor, run by run   median {np.median(ratios):6.1f}      ({spread}: each run's "
        "median tick / the floor timed around it)"
    )


if __name__ == "__main__":
    main()
