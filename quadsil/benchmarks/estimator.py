"""``quadsil bench estimator``: the embedded autopilot's two estimator outputs compared on the
paper's missions. The default is PX4's output predictor. ``QS_EKF_KIN_OUT=1`` is the
kinematically consistent output (autopilot/flight/estimator.py).

Each mission is flown twice, with the same seed, by the real command (``python -m quadsil fly
<mission> --speed max --no-zenoh --no-plot``), the second time with ``--param
QS_EKF_KIN_OUT=1``; lockstep, so the figures do not depend on the machine's load. Per mission,
output and axis it prints SIL/offline, the IAE of the true position
(quadsil/analysis/truth_analysis.py), the estimate's position and velocity error against the
truth and its kinematic mismatch, then the consistent output's truth IAE over the default's.
``--consistent-param NAME=VALUE`` adds a parameter to the consistent output's flights;
``--json FILE`` writes ``{"missions": {mission: {output: {...}}}}``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from quadsil.analysis.truth_analysis import (
    AXES,
    analyse,
)
from quadsil.benchmarks.common import add_json_option, work_directory, write_json_atomic
from quadsil.benchmarks.fly import _free_instance
from quadsil.model.reference_layout import MISSION_NAMES
from quadsil.runtime.errors import UsageError

#: (label, extra quadsil fly arguments) of the two outputs; the first is the baseline.
OUTPUTS = (("px4", ()), ("consistent", ("--param", "QS_EKF_KIN_OUT=1")))


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("estimator", help="the estimator's default and consistent outputs "
                       "against the vehicle's truth, on the paper's missions")  # fmt: skip
    p.add_argument("--missions", default=",".join(MISSION_NAMES),
                   help="comma-separated (default: all five)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="fly only the first S seconds of each mission")
    p.add_argument("--consistent-param", action="append", default=[], metavar="NAME=VALUE",
                   help="another autopilot parameter for the consistent output's flights "
                        "(repeatable; e.g. QS_EKF_KIN_TAUP=0.1)")
    p.add_argument("--seed", type=int, default=0, help="vehicle sensor-noise seed")
    p.add_argument("--instance", type=int, default=None, help="default: the first free one")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR",
                   help="keep the run directories under DIR")
    add_json_option(p)
    p.set_defaults(func=run)


def fly_once(args: argparse.Namespace, mission: str, extra: tuple[str, ...], out: Path) -> dict:
    """One ``quadsil fly`` run; its ``--json`` summary and the truth figures."""
    summary = out.with_suffix(".json")
    cmd = [sys.executable, "-m", "quadsil", "fly", mission, "--speed", "max", "--no-zenoh",
           "--no-plot", "--seed", str(args.seed), "--instance", str(args.instance),
           "--out", str(out), "--json", str(summary), *extra]  # fmt: skip
    if args.duration is not None:
        cmd += ["--duration", f"{args.duration:g}"]
    proc = subprocess.run(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True, timeout=900)  # fmt: skip
    if proc.returncode != 0 or not summary.exists():
        tail = (proc.stderr or "").strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"{mission}: quadsil fly exited with code {proc.returncode}: "
                           f"{tail[0]}")  # fmt: skip
    s = json.loads(summary.read_text())
    figures = analyse(out)
    for a in AXES:
        figures[a]["sil_over_offline"] = s["sil"][a]["iae"] / s["offline"][a]["iae"]
    return figures


def run(args: argparse.Namespace) -> int:
    missions = [m.strip() for m in args.missions.split(",") if m.strip()]
    unknown = [m for m in missions if m not in MISSION_NAMES]
    if unknown or not missions:
        raise UsageError(f"--missions: unknown {', '.join(unknown) or '(none)'}; "
                         f"choose from {', '.join(MISSION_NAMES)}")  # fmt: skip
    if args.instance is None:
        args.instance = _free_instance()
        if args.instance is None:
            raise UsageError("no free vehicle instance")
    work, tmp = work_directory(args.keep, "quadsil-bench-estimator-")
    results: dict[str, dict[str, dict]] = {}
    print(f"{'mission':<8}{'output':<12}{'axis':<5}{'SIL/offline':>12}{'IAE truth':>11}"
          f"{'pos rms mm':>12}{'vel rms mm/s':>14}{'mismatch mm/s':>15}")  # fmt: skip
    try:
        for mission in missions:
            results[mission] = {}
            for label, extra in OUTPUTS:
                if label == "consistent":
                    for item in args.consistent_param:
                        extra = (*extra, "--param", item)
                try:
                    f = fly_once(args, mission, extra, work / f"{mission}-{label}")
                except (RuntimeError, OSError, ValueError) as exc:
                    print(f"bench estimator: {exc}", file=sys.stderr)
                    return 1
                results[mission][label] = f
                for a in AXES:
                    x = f[a]
                    print(f"{mission:<8}{label:<12}{a:<5}{x['sil_over_offline']:>12.2f}"
                          f"{x['iae_truth']:>11.4f}{1e3 * x['pos_error_rms_m']:>12.1f}"
                          f"{1e3 * x['vel_error_rms_m_s']:>14.1f}"
                          f"{1e3 * x['kinematic_mismatch_rms_m_s']:>15.1f}", flush=True)
            base, new = (results[mission][label] for label, _ in OUTPUTS)
            ratios = ", ".join(f"{a} {new[a]['iae_truth'] / base[a]['iae_truth']:.3f}"
                               for a in AXES)  # fmt: skip
            print(f"{mission}: IAE truth, consistent / px4: {ratios}", flush=True)
    finally:
        if tmp is not None:
            tmp.cleanup()
    if args.json:
        write_json_atomic(args.json, {"seed": args.seed, "duration_s": args.duration,
                                      "missions": results})  # fmt: skip
    return 0
