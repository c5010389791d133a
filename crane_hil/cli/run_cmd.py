"""``crane-hil run``: the clamping experiment in simulation (``--sim``) or on an arm (``--port``)."""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import gc
import signal
import sys
from pathlib import Path
from typing import Any

from crane_hil import __version__
from crane_hil.cli import paths
from crane_hil.cli.help import Formatter, exit_codes
from crane_hil.cli.values import given, positive
from crane_hil.config import Config, load_config
from crane_hil.config.schema import MAX_START_DEG
from crane_hil.control.strategies import STRATEGIES, resolve_strategy
from crane_hil.errors import ConfigError, CraneHilError, SafetyFault
from crane_hil.recording.held_signals import HeldSignals
from crane_hil.runtime.experiment import ClampExperiment
from crane_hil.runtime.realtime import enter_realtime, leave_realtime, loop_clock
from crane_hil.runtime.session import Session, bus_session, sim_session


class Terminated(BaseException):
    """SIGTERM or SIGHUP (the terminal or the SSH session went away) arrived: unwind like Ctrl-C
    so the motors are stopped and the log is closed. ``signum``: which."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def what(self) -> str:
        return "terminated (SIGTERM)" if self.signum == signal.SIGTERM else "hung up (SIGHUP)"


#: the signals that end a run like Ctrl-C; their handlers are this command's while it runs
_ENDING_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


def _watchdog_ms(text: str) -> int:
    """--watchdog-ms: the register counts 20 ms steps, 1 to 127. There is no "off": a driver
    that dies must leave motors that stop on their own."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not 20 <= value <= 2540 or value % 20:
        raise argparse.ArgumentTypeError(
            f"--watchdog-ms must be a multiple of 20 from 20 to 2540 (the Bus Watchdog counts 20 ms "
            f"steps, 1 to 127), got {text!r}"
        )
    return value


#: the arm-bus options' defaults (hardware only; None on the command line means "not given")
DEFAULT_BAUD = 3_000_000
DEFAULT_WATCHDOG_MS = 100
DEFAULT_START_TOLERANCE_DEG = 5.0
#: the most it may be, deg: the bound of stop.start_max_deg too
MAX_START_TOLERANCE_DEG = MAX_START_DEG
DEFAULT_LIVE_PORT = 8765
DEFAULT_LIVE_HOST = "127.0.0.1"
#: options that need a real bus (``--port``), and those that need the simulation (``--sim``)
HARDWARE_ONLY = ("baud", "watchdog_ms", "ft_port", "ft_can", "start_tolerance_deg", "bus_wait")
SIM_ONLY = ("realtime", "dummy_stiffness")

EPILOG = exit_codes(
    "3    a safety stop (the supervisor stopped the run, also for a bus or port that failed "
    "mid-run; the summary says which condition)",
    "129  hung up (SIGHUP: the terminal or the SSH session went away)",
    "143  terminated (SIGTERM)",
) + """

Every exit stops the arm by its stop category: wherever the bus still works, the servos' own
position control holds the arm at the end (crane-hil park shows that state and leaves it; see its
help); the recording is closed.
Options given no value here take theirs from the configuration (config/default.toml)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run",
        help="run the clamping experiment (simulated or on the arm)",
        description="Run the article's clamping experiment through the fixed-rate loop, record "
        "every tick to MCAP, print a summary. --sim runs it on the MuJoCo plant; --port on a "
        "CRANE-X7 behind a U2D2 (or on crane-hil emulate's pty).",
        epilog=EPILOG,
        formatter_class=Formatter,
    )
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--sim", action="store_true", help="MuJoCo plant behind the simulated bus")
    where.add_argument("--port", type=given("--port", "a device path"),
                       help="U2D2 serial port of the arm (or an emulator's pty)")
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
    p.add_argument("--duration", type=positive("--duration"), metavar="S", help="seconds (default 8)")
    p.add_argument("--period", type=positive("--period"), metavar="S", help="loop period, s (default 0.002)")
    p.add_argument(
        "--l-index",
        type=positive("--l-index"),
        dest="l_index",
        metavar="N*s",
        help="momentum limit on all six axes, N*s (default 10)",
    )
    p.add_argument(
        "--dummy-stiffness",
        type=positive("--dummy-stiffness"),
        dest="dummy_stiffness",
        metavar="N/mm",
        help="sim only: dummy stiffness, N/mm (default 0.7; ISO/TS 15066 hand: 75)",
    )
    p.add_argument(
        "--force-cap",
        type=positive("--force-cap"),
        dest="force_cap",
        metavar="N",
        help="retreat when the measured contact force exceeds this, N (default 140, the "
        "ISO/TS 15066 quasi-static hand limit; 0 in the configuration switches it off)",
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="TOML file (precedence: command line > environment CRANE_HIL_* > file > defaults)",
    )
    p.add_argument(
        "--log", type=Path, metavar="PATH",
        help="MCAP recording (default runs/<time>-<backend>-<pattern>.mcap)",
    )
    p.add_argument(
        "--summary", type=Path, metavar="PATH",
        help="write the summary as JSON here (default: beside the log, <log>.summary.json)",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="sim only: run against the wall clock instead of simulated time (default: "
        "simulated time, as fast as the machine allows)",
    )
    p.add_argument("--baud", type=int, metavar="BPS",
                   help=f"arm only: bus baud rate (default {DEFAULT_BAUD})")
    p.add_argument(
        "--watchdog-ms",
        type=_watchdog_ms,
        dest="watchdog_ms",
        metavar="MS",
        help=f"arm only: Dynamixel Bus Watchdog, ms: 20 to 2540 in 20 ms steps; it cannot be "
        f"switched off (default {DEFAULT_WATCHDOG_MS})",
    )
    sensor = p.add_mutually_exclusive_group()
    sensor.add_argument("--ft-port", type=given("--ft-port", "a device path"), dest="ft_port", metavar="PORT",
                        help="arm only: DynPick serial port (default: no sensor)")
    sensor.add_argument("--ft-can", type=given("--ft-can", "INTERFACE:CHANNEL"), dest="ft_can",
                        metavar="INTERFACE:CHANNEL",
                        help="arm only: DynPick on CAN, INTERFACE:CHANNEL (default: no sensor)")
    p.add_argument(
        "--max-state-age",
        type=positive("--max-state-age"),
        metavar="S",
        dest="max_state_age",
        help="stop when the newest valid arm state is older than this, s (default: the Bus "
        "Watchdog minus 20 ms; must be > 2 periods and < the watchdog)",
    )
    p.add_argument(
        "--no-rt",
        action="store_true",
        dest="no_rt",
        help="--port: skip the real-time hygiene (SCHED_FIFO, CPU affinity, mlockall, GC off)",
    )
    p.add_argument(
        "--bus-wait",
        choices=("block", "spin"),
        dest="bus_wait",
        help="arm only: how the driver waits for each reply (loop.bus_wait): block sleeps until "
        "bytes arrive, spin polls as dynamixel-sdk does, a core busy while waiting (default block)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="arm only, with crane-hil emulate --lockstep: step the loop one period per tick as "
        "fast as replies come, with generous timeouts (deterministic tests; never on a real arm; "
        "default: off)",
    )
    p.add_argument(
        "--start-tolerance-deg",
        type=positive("--start-tolerance-deg", MAX_START_TOLERANCE_DEG, "deg"),
        dest="start_tolerance_deg",
        metavar="DEG",
        help="arm only: largest joint distance from the start posture to start from, degrees, at "
        f"most {MAX_START_TOLERANCE_DEG:g} (as stop.start_max_deg; default {DEFAULT_START_TOLERANCE_DEG:g})",
    )
    live = p.add_argument_group(
        "live view", "Serve the run while it happens over the Foxglove WebSocket protocol: open "
        "Foxglove, 'Open connection', Foxglove WebSocket, ws://HOST:PORT (docs/recording.md)."
    )
    live.add_argument("--live", action="store_true",
                      help="serve the run live (default: off)")
    live.add_argument("--live-port", type=_port, dest="live_port", metavar="N",
                      help=f"TCP port of the live view, 0 = any free one (default "
                      f"{DEFAULT_LIVE_PORT})")
    live.add_argument("--live-host", type=given("--live-host", "an address"), dest="live_host",
                      metavar="HOST",
                      help=f"address to listen on (default {DEFAULT_LIVE_HOST}, this machine "
                      "only; 0.0.0.0 serves every network the machine is on)")
    p.set_defaults(func=run)


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--live-port must be an integer, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"--live-port must be in 0..65535, got {value}")
    return value


def _flag(attr: str) -> str:
    return "--" + attr.replace("_", "-")


def _listed(flags: list[str]) -> str:
    return f"{flags[0]} applies" if len(flags) == 1 else f"{', '.join(flags)} apply"


def check_options(args: argparse.Namespace) -> None:
    """Options for the other backend, or live options without --live: one-line ConfigError."""
    if args.sim:
        given = [_flag(a) for a in HARDWARE_ONLY if getattr(args, a) is not None]
        if given:
            raise ConfigError(
                f"{_listed(given)} to --port only (a real arm or an emulator); --sim "
                "has no serial bus, watchdog or sensor port"
            )
    else:
        given = [_flag(a) for a in SIM_ONLY if getattr(args, a) not in (None, False)]
        if given:
            raise ConfigError(
                f"{_listed(given)} to --sim only (a real arm runs in real time and "
                "touches a real dummy)"
            )
    if not args.live:
        given = [_flag(a) for a in ("live_port", "live_host") if getattr(args, a) is not None]
        if given:
            raise ConfigError(f"{', '.join(given)} {'needs' if len(given) == 1 else 'need'} --live")


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for attr, key in (
        ("pattern", "control.pattern"),
        ("controller", "control.strategy"),
        ("duration", "experiment.duration"),
        ("period", "loop.period"),
        ("bus_wait", "loop.bus_wait"),
        ("l_index", "control.l_index"),
        ("dummy_stiffness", "plant.dummy_stiffness"),
        ("force_cap", "safety.force_cap"),
        ("max_state_age", "safety.max_state_age"),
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
    if args.sim and args.lockstep:
        raise ConfigError("--lockstep applies to --port (with crane-hil emulate --lockstep)")
    if args.sim:
        return sim_session(cfg, realtime=args.realtime), "sim"
    if resolve_strategy(cfg.control.strategy, cfg.control.pattern).detector == "force" and not (
        args.ft_port or args.ft_can
    ):
        raise ConfigError("--controller force-stop needs a force sensor: give --ft-port or --ft-can")
    tolerance = args.start_tolerance_deg
    return bus_session(
        cfg,
        args.port,
        baud=args.baud if args.baud is not None else DEFAULT_BAUD,
        watchdog_ms=args.watchdog_ms if args.watchdog_ms is not None else DEFAULT_WATCHDOG_MS,
        ft_port=args.ft_port,
        ft_can=args.ft_can,
        start_tolerance_deg=tolerance if tolerance is not None else DEFAULT_START_TOLERANCE_DEG,
        lockstep=args.lockstep,
    ), "dynamixel"


def _live_view(args: argparse.Namespace):
    """The live view's sink, serving already (None without --live)."""
    if not args.live:
        return None
    from crane_hil.model.robot import RobotModel
    from crane_hil.recording.live import LiveView

    view = LiveView(
        host=args.live_host or DEFAULT_LIVE_HOST,
        port=args.live_port if args.live_port is not None else DEFAULT_LIVE_PORT,
        # a model of its own: the live view's thread must not share the tick's Pinocchio data
        frame_poses=RobotModel.from_mjcf().frame_poses,
    )
    print(f"live view: {view.url} (Foxglove: Open connection > Foxglove WebSocket)",
          file=sys.stderr, flush=True)
    return view


def _silent_motors(experiment: ClampExperiment, backend: str) -> str:
    """What a held arm's line adds for the joints whose motors did not answer the stop (empty for
    none): which joint and ID, what was sent to it, what to do."""
    report = experiment.stop_report
    if not report.silent_joints:
        return ""
    ids = {j.name: j.dxl_id for j in experiment.s.arm_profile.joints}
    sent = [j for j in report.silent_joints if j not in report.left_alone]
    named = [f"{j} (ID {ids[j]})" for j in report.silent_joints]
    parts = []
    if sent:
        parts.append(f"{', '.join(f'{j} (ID {ids[j]})' for j in sent)} did not answer: its hold "
                     "was sent with the others' (Sync Writes, which have no reply) but could not "
                     "be confirmed: it holds if the motor still hears the bus, else it is limp")
    if report.left_alone:
        parts.append(f"{', '.join(f'{j} (ID {ids[j]})' for j in report.left_alone)} did not "
                     "answer, and its last known posture was too old to hold it at: nothing was "
                     "sent to it; it keeps its last goal current until its Bus Watchdog stops it "
                     "once this driver has exited, then it is limp")
    if backend == "sim":
        return "; " + "; ".join(parts)
    return ("; " + "; ".join(parts) + f"; support the arm, check the cable and power of "
            f"{' and '.join(named)}, then crane-hil park status --port P")


def _motor_state(experiment: ClampExperiment | None, backend: str) -> str:
    report = getattr(experiment, "stop_report", None)
    if report is not None and report.end_state == "held" and experiment.stopped_cleanly:
        limp = ", ".join(report.limp_joints)
        silent = _silent_motors(experiment, backend)
        if backend == "sim":  # nothing is left holding once the process ends
            return ("simulated arm held by the servos' position control when the run ended"
                    + (f" except {limp} (hardware error: torque off)" if limp else "") + silent)
        if silent:
            backed = (f" (the joints that answer backed the tool off {report.backoff_m * 1e3:.0f} mm "
                      "first)" if report.backoff_m > 0 else "")
            return (f"arm held by the servos' position control{backed}, but not every joint"
                    + (f": {limp} is limp (hardware error: crane-hil park reboot --port P once "
                       "the arm is supported)" if limp else "") + silent)
        if limp:
            # park rest refuses until then (that joint cannot reach the rest posture)
            return (f"arm held by the servos' position control except {limp} (hardware error: "
                    "its servo cut its own torque and needs a reboot: support the arm, then "
                    "crane-hil park reboot --port P reboots that motor alone (or power-cycle the "
                    "servos); crane-hil park status --port P shows the error, park off --yes "
                    "drops the held joints)")
        return ("arm held by the servos' position control (crane-hil park status | rest | off "
                "--port P)")
    if report is not None and report.end_state == "untouched":
        # the start-up ended before any torque came on: the arm did not fall because of the run
        return "torque never came on: the arm is as the run found it (torque off)"
    if experiment is not None and experiment.stopped_cleanly:
        return "motors at zero current, torque off (the arm falls)"
    if experiment is not None and experiment.close_writes_sent:
        return ("the bus did not confirm the stop, but the torque-off writes were sent (their "
                "replies lost): the arm is most likely limp, torque off (it falls); check the arm")
    return (
        "the bus did not confirm the stop: the Bus Watchdog stops the motors within its "
        "time; check the arm"
    )


def _say_where_the_arm_is(experiment: ClampExperiment | None, backend: str) -> None:
    """After a run that an error ended once its loop was under way: one line on the arm's state
    (the error's own line follows)."""
    if experiment is not None and experiment.started:
        print(f"crane-hil run: stopped by an error: {_motor_state(experiment, backend)}",
              file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    from crane_hil.recording.log import Recorder

    check_options(args)
    paths.file_name("--log", args.log)
    paths.file_name("--summary", args.summary)
    if args.log is not None:  # (a default log has a fresh name)
        paths.distinct(("--log", args.log),
                       ("--summary", args.summary or args.log.with_suffix(".summary.json")))
    # found now, not after the run (the default summary goes beside the log)
    if args.log is not None:
        paths.writable("recording", args.log)
    if args.summary is not None:
        paths.writable("summary", args.summary)
    cfg = load_config(args.config, overrides=_overrides(args))
    # the live view first: a simulated plant on the wall clock (--realtime) runs from the moment
    # its session exists, and the view takes a moment to start (its own model, the server)
    live = _live_view(args)
    try:
        session, backend = _build_session(args, cfg)
    except BaseException:
        if live is not None:
            live.close()
        raise
    log_path = args.log or _default_log(backend, cfg.control.pattern)
    summary_path = args.summary or log_path.with_suffix(".summary.json")
    meta = {
        "crane_hil_version": __version__,
        "backend": backend,
        "pattern": cfg.control.pattern,
        "controller": resolve_strategy(cfg.control.strategy, cfg.control.pattern).name,
        "period": cfg.loop.period,
        "max_state_age_s": session.supervisor_config.max_state_age,
        "config": cfg.to_dict(),
        "started_at": _dt.datetime.now(_dt.UTC).isoformat(),
        "command_line": sys.argv,
    }
    previous = {number: signal.getsignal(number) for number in (signal.SIGINT, *_ENDING_SIGNALS)}

    def on_ending_signal(signum, frame):  # noqa: ARG001 - signal API
        raise Terminated(signum)

    for number in _ENDING_SIGNALS:
        signal.signal(number, on_ending_signal)
    # Ctrl-C always stops the run, also when the driver was started with SIGINT ignored (in the
    # background of a script, say: `kill -INT` must still reach the controlled stop)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    exit_code = 0
    experiment = None
    recorder = None
    try:
        # a simulated run computes flat out: its rows are encoded by a writer process on the other
        # core (the live view is a sink in this process, so a run with one encodes here)
        sinks = (live,) if live else ()
        in_process = backend != "sim" or bool(sinks)
        with Recorder(log_path, meta=meta, sinks=sinks, writer_process=not in_process) as recorder:
            session.recorder = recorder
            experiment = ClampExperiment(session, cfg.experiment.duration)
            rt = None

            def on_open() -> None:  # the devices answer: the loop may now take the CPU
                nonlocal rt
                rt = enter_realtime(enabled=not args.no_rt)
                print(f"crane-hil run: {rt.line()}", file=sys.stderr)
                session.clock = loop_clock(rt)
                recorder.event(0.0, "realtime", "real-time hygiene", **rt.as_dict())

            try:
                gc.freeze()  # start-up heap out of full GC passes (10-30 ms stalls at 2 ms)
                wall_clock_loop = backend == "dynamixel" and not args.lockstep
                experiment.run(on_open=on_open if wall_clock_loop else None)
            except SafetyFault as fault:
                print(f"crane-hil run: safety stop: {fault}", file=sys.stderr)
                exit_code = 3
            finally:
                if rt is not None:
                    leave_realtime(rt)
    except CraneHilError:
        # the run never started (a port that does not open, an arm off the start posture): a
        # recording without a tick holds nothing to read; the error line says what happened
        if recorder is not None and recorder.rows.count == 0:
            log_path.unlink(missing_ok=True)
        _say_where_the_arm_is(experiment, backend)
        raise
    except KeyboardInterrupt:
        print(
            f"crane-hil run: interrupted (Ctrl-C): {_motor_state(experiment, backend)}; recording "
            f"closed: {log_path}",
            file=sys.stderr,
        )
        exit_code = 130
    except Terminated as ended:
        print(
            f"crane-hil run: {ended.what}: {_motor_state(experiment, backend)}; recording "
            f"closed: {log_path}",
            file=sys.stderr,
        )
        exit_code = 128 + ended.signum
    except Exception:  # a bug: where the arm is, then the traceback
        _say_where_the_arm_is(experiment, backend)
        raise
    finally:
        if live is not None:  # the recorder closed it already, unless it never started
            live.close()
            print(f"live view: sent {live.sent} messages, dropped {live.dropped} (queue full)",
                  file=sys.stderr)
    # the arm is held and the recording closed: a signal from here on waits until the summary is
    # printed and written (the run's figures are the point of it), then gives its exit code
    held = HeldSignals()
    try:
        with contextlib.suppress(Terminated, KeyboardInterrupt), held:
            exit_code = _report(experiment, recorder, backend, log_path, summary_path, exit_code)
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
    if held.caught:
        number = held.caught[0]
        what = "interrupted (Ctrl-C)" if number == signal.SIGINT else Terminated(number).what
        print(f"crane-hil run: {what} while the summary was written; it is complete", file=sys.stderr)
        exit_code = exit_code or 128 + number
    return exit_code


def _report(experiment: ClampExperiment | None, recorder, backend: str,
            log_path: Path, summary_path: Path, exit_code: int) -> int:
    """Print the run's summary and write it as JSON; the command's exit code."""
    from crane_hil.recording.summary import format_summary, summarize_recorder, write_summary_json

    if experiment is None or experiment.result is None or recorder is None or not log_path.exists():
        return exit_code or 1
    summary = summarize_recorder(recorder)
    # the loop's own figures, less those the summary already gives (one tick count, one p99)
    summary["loop"] = {
        key: value for key, value in experiment.result.loop_stats.items()
        if key not in ("ticks", "overruns", "compute_median_ms", "compute_p99_ms")
    }
    stop = experiment.result.stop
    if stop is not None:  # how the arm was left: the joints a held arm does not hold for sure
        summary["stop"] = {"category": stop.category, "end_state": stop.end_state,
                           "backoff_m": stop.backoff_m,
                           "limp_joints": list(stop.limp_joints),
                           "silent_joints": list(stop.silent_joints),
                           "left_alone": list(stop.left_alone)}
    stats = getattr(experiment.s.bus, "stats", None)
    if stats:  # the driver's counts: its reads and retries, late or stale replies, resent switches
        summary["bus"] = dict(stats)
    print(format_summary(summary))
    if exit_code in (0, 3):
        print(f"crane-hil run: {_motor_state(experiment, backend)}", file=sys.stderr)
    try:
        write_summary_json(summary, summary_path)
    except CraneHilError as exc:  # the run's own exit code stays (a safety stop, a signal)
        print(f"crane-hil run: error: {exc}", file=sys.stderr)
        print(f"log: {log_path}")
        return exit_code or exc.exit_code
    print(f"log: {log_path}\nsummary: {summary_path}")
    return exit_code
