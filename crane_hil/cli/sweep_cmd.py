"""``crane-hil sweep``: safety maps, many simulated runs over a grid of configurations and controllers."""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from crane_hil.cli.values import given
from crane_hil.errors import ConfigError


class Terminated(BaseException):
    """SIGTERM arrived: stop like Ctrl-C, keeping every finished row."""


def _on_sigterm(signum, frame):  # noqa: ARG001 - signal API
    raise Terminated()


def _default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _count(kind: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{kind} must be an integer >= 1, got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{kind} must be an integer >= 1, got {text!r}")
        return value

    return parse


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--duration must be a number of seconds, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"--duration must be > 0, got {text!r}")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="safety maps: simulated runs over a grid of config values and controllers",
        description="Run the simulated clamping experiment over every combination of --grid values, "
        "--controllers and seeds (each cell an independent `run --sim`), write results.csv, heat maps "
        "map_<metric>.png and summary.md into --out. A second call into the same folder skips the "
        "cells it has done.",
    )
    p.add_argument(
        "--grid",
        action="append",
        required=True,
        metavar="KEY=V1,V2,...",
        help="a config key and its values, or start:stop:n (repeatable, one key each), "
        "e.g. plant.dummy_stiffness=0.7,75, experiment.speed=0.05:0.25:5 or "
        "control.kp=[2000,2000,1000,50,50,50],2000; keys not in the grid keep their configured value",
    )
    p.add_argument(
        "--controllers",
        default="article",
        metavar="A,B,...",
        help="controllers to compare (control.strategy names; default article)",
    )
    p.add_argument(
        "--seeds",
        type=_count("--seeds"),
        default=1,
        help="seeds 0..N-1 per cell (sensor and encoder noise; default 1)",
    )
    p.add_argument("--duration", type=_seconds, help="seconds per run (default: experiment.duration)")
    p.add_argument(
        "--workers",
        type=_count("--workers"),
        default=None,
        help="cells run at once (default: all cores this process may use)",
    )
    p.add_argument("--engine", default="pool", help="pool (local processes, default) or ray")
    p.add_argument(
        "--address",
        help="Ray cluster address host:port or ray://host:port "
        "(default: RAY_ADDRESS; none: a local Ray of --workers CPUs)",
    )
    p.add_argument("--config", type=Path, help="TOML file under the grid (as for run; default: none)")
    p.add_argument("--out", type=given("--out", "a folder name", Path), required=True,
                   help="folder for results.csv, maps, summary.md")
    p.set_defaults(func=sweep)


def sweep(args: argparse.Namespace) -> int:
    from crane_hil.sweep.engines import ENGINES, make_engine
    from crane_hil.sweep.grid import build_cells, parse_controllers, parse_grid
    from crane_hil.sweep.results import ResultsFile, row_of

    if args.engine not in ENGINES:
        raise ConfigError(f"--engine {args.engine}: unknown engine; known: {', '.join(ENGINES)}")
    grid = parse_grid(args.grid)
    controllers = parse_controllers(args.controllers)
    cells = build_cells(grid, controllers, args.seeds, args.duration, args.config)
    workers = args.workers or _default_workers()
    address = args.address or (os.environ.get("RAY_ADDRESS") if args.engine == "ray" else None)
    engine = make_engine(args.engine, workers, address)
    keys = [key for key, _ in grid]
    with ResultsFile(args.out, keys) as results:
        done = results.done
        todo = [cell for cell in cells if cell.key not in done]
        skipped = len(cells) - len(todo)
        retried = sum(1 for c in todo if c.key in results.latest())
        print(
            f"crane-hil sweep: {len(cells)} cells ({len(controllers)} controllers x "
            f"{len(cells) // len(controllers) // args.seeds} grid points x {args.seeds} seeds) on "
            f"{engine.name} with {workers} workers; skipped {skipped} already in {results.path}"
            + (f" ({retried} that crashed before run again)" if retried else ""),
            flush=True,
        )
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
        try:
            finished = _run(engine, todo, results, row_of)
        finally:
            signal.signal(signal.SIGTERM, previous)
        if isinstance(finished, str):
            print(
                f"crane-hil sweep: interrupted ({finished}): {len(results.rows)} rows kept in "
                f"{results.path}; run the same command again to go on",
                file=sys.stderr,
            )
            return 130 if finished == "Ctrl-C" else 143
        latest = results.latest()
        rows = [latest[c.key] for c in cells if c.key in latest]
    written = _outputs(args, rows, grid, controllers, cells)
    stops = sum(row["outcome"].startswith("safety-stop") for row in rows)
    crashed = sum(row["outcome"].startswith("crashed") for row in rows)
    print(
        f"crane-hil sweep: {len(rows)} rows ({finished} run now, {skipped} skipped), {stops} "
        f"safety stops, {crashed} crashed; wrote {results.path}, " + ", ".join(str(p) for p in written)
    )
    return 0


def _run(engine, todo, results, row_of) -> int | str:
    """Run the cells, appending each row as it finishes: how many ran, or "Ctrl-C" / "SIGTERM"
    when a signal stopped the sweep (the engine is closed either way)."""
    from crane_hil.sweep.progress import Progress

    progress = Progress(len(todo))
    count = 0
    try:
        for cell, result in engine.run(todo):
            row = row_of(cell, result)
            results.append(row)
            count += 1
            label = " ".join(
                [cell.controller, *(f"{k}={row[k]}" for k, _ in cell.values), f"seed={cell.seed}"]
            )
            progress.update(label, row["outcome"], result.get("wall_s"))
    except (KeyboardInterrupt, Terminated) as stop:
        engine.close()
        progress.close()
        return "Ctrl-C" if isinstance(stop, KeyboardInterrupt) else "SIGTERM"
    finally:
        engine.close()
    progress.close()
    return count


def _outputs(args, rows, grid, controllers, cells) -> list[Path]:
    from crane_hil.sweep.maps import Table, draw_map, metrics, summary_markdown
    from crane_hil.sweep.results import text_of

    config = cells[0].config
    specs = metrics(float(config["control"]["l_index"][2]), float(config["safety"]["max_retreat_m"]) * 1e3)
    keys = [key for key, _ in grid]
    table = Table(rows, keys, controllers, [[text_of(v) for v in values] for _, values in grid])
    written = []
    for metric, spec in specs.items():
        written.append(draw_map(table, metric, spec, args.out / f"map_{metric}.png", args.seeds))
    grid_text = "; ".join(f"{key} = {', '.join(text_of(v) for v in values)}" for key, values in grid)
    duration = config["experiment"]["duration"]
    header = (
        f"# Safety map\n\n`crane-hil sweep`: {grid_text}; controllers {', '.join(controllers)}; "
        f"{args.seeds} seed(s); {duration:g} s per run; {len(rows)} cells."
    )
    path = args.out / "summary.md"
    path.write_text(summary_markdown(table, specs, header))
    written.append(path)
    return written
