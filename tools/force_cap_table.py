"""The momentum limit, the force cap and both, on the default dummy and on the ISO/TS 15066 hand.

Runs ``crane-hil run --sim`` (pattern III) six times through the CLI, exactly as a user would, and
prints the README's Markdown table: peak and final contact force and maximum momentum (measured by
the simulated sensor), plus how the run ended. "Momentum limit alone" switches the force cap off
(``--force-cap 0`` is not accepted by the CLI, so the config key ``safety.force_cap = 0`` is set
through the environment); "force cap alone" sets L_index out of reach (1000 N*s).

Run: ``.venv/bin/python tools/force_cap_table.py [--cap-dummy 3] [--cap-hand 20]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

CASES = (
    ("momentum limit alone", {"CRANE_HIL_SAFETY_FORCE_CAP": "0"}, []),
    ("force cap alone", {}, ["--l-index", "1000", "--force-cap", "{cap}"]),
    ("both", {}, ["--force-cap", "{cap}"]),
)


def run(dummy: float, cap: float, env_extra: dict[str, str], args: list[str], folder: Path) -> dict:
    summary = folder / f"s-{len(list(folder.iterdir()))}.json"
    cmd = [
        sys.executable,
        "-m",
        "crane_hil",
        "run",
        "--sim",
        "--dummy-stiffness",
        str(dummy),
        "--log",
        str(summary.with_suffix(".mcap")),
        "--summary",
        str(summary),
    ]
    cmd += [a.format(cap=cap) for a in args]
    env = {**os.environ, **env_extra}
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    result = json.loads(summary.read_text()) if summary.exists() else {}
    result["exit"] = done.returncode
    result["stderr"] = done.stderr.strip().splitlines()[-1] if done.stderr.strip() else ""
    result["command"] = " ".join(["crane-hil"] + cmd[3:-4] + [a.format(cap=cap) for a in args])
    result["env"] = " ".join(f"{k}={v}" for k, v in env_extra.items())
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cap-dummy", type=float, default=3.0, help="force cap on the dummy, N")
    parser.add_argument("--cap-hand", type=float, default=20.0, help="force cap on the hand, N")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for dummy, cap, label in (
            (0.7, args.cap_dummy, "default dummy 0.7 N/mm"),
            (75.0, args.cap_hand, "ISO hand 75 N/mm"),
        ):
            for name, env, extra in CASES:
                r = run(dummy, cap, env, extra, Path(tmp))
                rows.append((label, name, cap if "cap" in name or name == "both" else None, r))
    print("| dummy | limit | cap N | peak F N | final F N | max L N*s | end |")
    print("|---|---|---|---|---|---|---|")
    for label, name, cap, r in rows:
        end = "completed" if r["exit"] == 0 else f"exit {r['exit']}: {r['stderr']}"
        print(
            f"| {label} | {name} | {'-' if cap is None else f'{cap:g}'} | "
            f"{r.get('peak_abs_F_meas_z', float('nan')):.2f} | "
            f"{r.get('final_abs_F_meas_z', float('nan')):.2f} | "
            f"{r.get('max_abs_L_meas_z', float('nan')):.2f} | {end} |"
        )


if __name__ == "__main__":
    main()
