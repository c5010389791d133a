"""``crane-hil run``: the clamping experiment in simulation (``--sim``) or on an arm (``--port``)."""

from __future__ import annotations

import argparse
import datetime as _dt
import gc
import signal
import sys
from pathlib import Path
from typing import Any

import numpy as np

from crane_hil import __version__
from crane_hil.config import Config, load_config
from crane_hil.control.strategies import STRATEGIES, resolve_strategy
from crane_hil.errors import ConfigError, SafetyFault
from crane_hil.runtime.experiment import ClampExperiment
from crane_hil.runtime.session import Session, bus_session, sim_session


class Terminated(BaseException):
    """SIGTERM arrived: unwind like Ctrl-C so the motors are stopped and the log is closed."""


def _positive(kind: str):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{kind} must be a number, got {text!r}") from None
        if not (value > 0 and np.isfinite(value)):
            raise argparse.ArgumentTypeError(f"{kind} must be > 0, got {text!r}")
        return value

    return parse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run",
        help="run the clamping experiment (simulated or on the arm)",
        description="Run the article's clamping experiment through the fixed-rate loop, record "
        "every tick to MCAP, print a summary.",
    )
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--sim", action="store_true", help="MuJoCo plant behind the simulated bus")
    where.add_argument("--port", help="U2D2 serial port of the arm (or an emulator's pty)")
    p.add_argument(
        "--pattern",
        choices=("I", "II", "III"),
        help="I: controller only, II: + observer, III: + reshaping (default III); the same as "
        "--controller pattern-I, pattern-II, article+cap",
    )
    p.add_argument(
        "--controller",
        choices=("auto", *STRATEGIES),
        help="contact-safety strategy (control.strategy; default: the pattern's own): the "
        "article's patterns or a baseline; giving it with a --pattern it does not run is an error",
    )
    p.add_argument("--duration", type=_positive("--duration"), help="seconds (default 8)")
    p.add_argument("--period", type=_positive("--period"), help="loop period, s (default 0.002)")
    p.add_argument(
        "--l-index",
        type=_positive("--l-index"),
        dest="l_index",
        help="momentum limit on all six axes, N*s (default 10)",
    )
    p.add_argument(
        "--dummy-stiffness",
        type=_positive("--dummy-stiffness"),
        dest="dummy_stiffness",
        help="sim only: dummy stiffness, N/mm (default 0.7; ISO/TS 15066 hand: 75)",
    )
    p.add_argument(
        "--force-cap",
        type=_positive("--force-cap"),
        dest="force_cap",
        help="retreat when the measured contact force exceeds this, N "
        "(ISO/TS 15066 quasi-static hand limit: 140)",
    )
    p.add_argument(
        "--config",
        type=Path,
        help="TOML file (precedence: command line > environment CRANE_HIL_* > file > defaults)",
    )
    p.add_argument(
        "--log", type=Path, help="MCAP recording (default runs/<time>-<backend>-<pattern>.mcap)"
    )
    p.add_argument(
        "--summary", type=Path, help="write the summary as JSON here (default: beside the log)"
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="sim only: run against the wall clock instead of simulated time",
    )
    p.add_argument("--baud", type=int, default=3_000_000, help="arm bus baud rate (default 3 Mbps)")
    p.add_argument(
        "--watchdog-ms",
        type=int,
        default=100,
        dest="watchdog_ms",
        help="Dynamixel Bus Watchdog, ms (20 ms steps; default 100)",
    )
    sensor = p.add_mutually_exclusive_group()
    sensor.add_argument("--ft-port", dest="ft_port", help="DynPick serial port")
    sensor.add_argument("--ft-can", dest="ft_can", help="DynPick on CAN, INTERFACE:CHANNEL")
    p.add_argument(
        "--start-tolerance-deg",
        type=_positive("--start-tolerance-deg"),
        default=5.0,
        dest="start_tolerance_deg",
        help="largest joint distance from the start posture to start from (default 5)",
    )
    p.set_defaults(func=run)


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for attr, key in (
        ("pattern", "control.pattern"),
        ("controller", "control.strategy"),
        ("duration", "experiment.duration"),
        ("period", "loop.period"),
        ("l_index", "control.l_index"),
        ("dummy_stiffness", "plant.dummy_stiffness"),
        ("force_cap", "safety.force_cap"),
    ):
        value = getattr(args, attr)
        if value is not None:
            out[key] = value
    return out


def _default_log(backend: str, pattern: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    path = Path("runs") / f"{stamp}-{backend}-{pattern}.mcap"
    n = 1
    while path.exists():
        n += 1
        path = Path("runs") / f"{stamp}-{backend}-{pattern}-{n}.mcap"
    return path


def _build_session(args: argparse.Namespace, cfg: Config) -> tuple[Session, str]:
    if args.sim:
        return sim_session(cfg, realtime=args.realtime), "sim"
    if resolve_strategy(cfg.control.strategy, cfg.control.pattern).detector == "force" and not (
        args.ft_port or args.ft_can
    ):
        raise ConfigError("--controller force-stop needs a force sensor: give --ft-port or --ft-can")
    if args.realtime or args.dummy_stiffness is not None:
        raise ConfigError(
            "--realtime and --dummy-stiffness apply to --sim only (a real arm runs "
            "in real time and touches a real dummy)"
        )
    return bus_session(
        cfg,
        args.port,
        baud=args.baud,
        watchdog_ms=args.watchdog_ms,
        ft_port=args.ft_port,
        ft_can=args.ft_can,
        start_tolerance_deg=args.start_tolerance_deg,
    ), "dynamixel"


def _motor_state(experiment: ClampExperiment | None) -> str:
    if experiment is not None and experiment.stopped_cleanly:
        return "motors at zero current, torque off"
    return (
        "the bus did not confirm the stop: the Bus Watchdog stops the motors within its "
        "time; check the arm"
    )


def run(args: argparse.Namespace) -> int:
    from crane_hil.recording.log import Recorder
    from crane_hil.recording.summary import format_summary, summarize_recorder, write_summary_json

    cfg = load_config(args.config, overrides=_overrides(args))
    session, backend = _build_session(args, cfg)
    log_path = args.log or _default_log(backend, cfg.control.pattern)
    summary_path = args.summary or log_path.with_suffix(".summary.json")
    meta = {
        "crane_hil_version": __version__,
        "backend": backend,
        "pattern": cfg.control.pattern,
        "controller": resolve_strategy(cfg.control.strategy, cfg.control.pattern).name,
        "period": cfg.loop.period,
        "config": cfg.to_dict(),
        "started_at": _dt.datetime.now(_dt.UTC).isoformat(),
        "command_line": sys.argv,
    }
    previous = signal.getsignal(signal.SIGTERM)

    def on_sigterm(signum, frame):  # noqa: ARG001 - signal API
        raise Terminated()

    signal.signal(signal.SIGTERM, on_sigterm)
    exit_code = 0
    experiment = None
    recorder = None
    try:
        with Recorder(log_path, meta=meta) as recorder:
            session.recorder = recorder
            experiment = ClampExperiment(session, cfg.experiment.duration)
            try:
                gc.freeze()  # start-up heap out of full GC passes (10-30 ms stalls at 2 ms)
                experiment.run()
            except SafetyFault as fault:
                print(f"crane-hil run: safety stop: {fault}", file=sys.stderr)
                exit_code = 3
    except KeyboardInterrupt:
        print(
            f"crane-hil run: interrupted (Ctrl-C): {_motor_state(experiment)}; recording "
            f"closed: {log_path}",
            file=sys.stderr,
        )
        exit_code = 130
    except Terminated:
        print(
            f"crane-hil run: terminated (SIGTERM): {_motor_state(experiment)}; recording "
            f"closed: {log_path}",
            file=sys.stderr,
        )
        exit_code = 143
    finally:
        signal.signal(signal.SIGTERM, previous)
    if experiment is None or experiment.result is None or recorder is None or not log_path.exists():
        return exit_code or 1
    summary = summarize_recorder(recorder)
    summary["loop"] = experiment.result.loop_stats
    summary["fault"] = experiment.result.fault
    write_summary_json(summary, summary_path)
    print(format_summary(summary))
    print(f"log: {log_path}\nsummary: {summary_path}")
    return exit_code
