"""The processes of a ``quadsil fly`` run: their command lines, and how the run ended.

The vehicle's and the embedded autopilot's command lines (with the ``--param`` file of the
embedded autopilot), the watch on the vehicle's log for its crash report, the vehicle's final
state from its manifest, and the manifest's ``"ended"`` from all of these.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import re
import signal
import sys
from pathlib import Path

from quadsil.runtime.errors import UsageError
from quadsil.runtime.px4_up import vehicle_clock_args


def process_names(args: argparse.Namespace) -> list[str]:
    """The processes :func:`process_commands` starts for ``args``, in its order."""
    return ["vehicle", "autopilot"] if args.autopilot == "embedded" else ["vehicle"]


def process_commands(args: argparse.Namespace, out: Path, speed: float | None,
                     vehicle_disturbance: str) -> list[tuple[str, list[str]]]:
    """(name, command line) of the vehicle and, with the embedded autopilot, the autopilot."""
    py = [sys.executable, "-m", "quadsil"]
    verbosity = ["-v"] * int(getattr(args, "verbose", 0) or 0)
    i = str(args.instance)
    veh = [*py, *verbosity, "vehicle", "--airframe", args.airframe, "--instance", i,
           "--seed", str(args.seed), "--out", str(out / "vehicle")]
    if speed == 0.0:
        veh += ["--realtime"]
    elif args.autopilot == "px4":
        # PX4 paces nothing: the vehicle waits for PX4's answer and the offboard node's (a
        # lockstep participant) every step, and holds its wall clock to at most N x
        veh += [*vehicle_clock_args(math.inf if speed is None else speed), "--hold-on-crash"]
    else:
        # the flight ends at the crash's simulated time, not when the watcher reads of it
        veh += ["--lockstep", "--hold-on-crash"]
    if vehicle_disturbance != "none":
        veh += ["--disturbance", vehicle_disturbance]
    cmds = [("vehicle", veh)]
    if args.autopilot == "embedded":
        ap = [*py, *verbosity, "autopilot", "--instance", i, "--airframe", args.airframe,
              "--estimator", args.estimator, "--attitude-controller", args.attitude_controller]
        if speed:
            ap += ["--pace", f"{speed:g}"]
        if speed != 0.0:  # lockstep: the node's answers become part of it
            ap += ["--offboard-lockstep"]
        # the clock starts once the node is heard: its build (compiles on a first run) must
        # not let the vehicle and autopilot fly past the mission's planned start
        ap += ["--wait-for-client"]
        if getattr(args, "signing_key", None) is not None:
            ap += ["--signing-key", str(args.signing_key)]
        params = getattr(args, "params", None)
        if params:
            directory = _write_embedded_params(params, out / "params", args.instance)
            ap += ["--params-dir", str(directory)]
        cmds.append(("autopilot", ap))
    return cmds


def parse_params(items: list[str], autopilot: str, instance: int) -> dict[str, float]:
    """``--param NAME=VALUE`` items -> {NAME: value}; for the embedded autopilot the names and
    ranges are checked against its parameter table (UsageError), PX4 checks its own."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, text = str(item).partition("=")
        name = name.strip().upper()
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not name or not math.isfinite(value):
            raise UsageError(f"--param wants NAME=VALUE with a finite number, got {item!r}")
        out[name] = int(value) if value.is_integer() else value
    if autopilot == "embedded" and out:
        from quadsil.autopilot.flight.params import ParamStore

        store = ParamStore(instance, None)
        for name, value in out.items():
            reason = store.check(name, value) if name in store.names() else "unknown parameter"
            if reason:
                raise UsageError(f"--param {name}={value}: {reason} (embedded autopilot)")
    return out


def _write_embedded_params(params: dict[str, float], directory: Path, instance: int) -> Path:
    """The embedded autopilot's persisted-parameter file (autopilot/flight/params.py format)."""
    import json

    directory.mkdir(parents=True, exist_ok=True)
    (directory / f"params_{instance}.json").write_text(json.dumps(params, indent=1,
                                                                   sort_keys=True))
    return directory


class CrashWatch:
    """Follows the vehicle's log for its crash report (bridge/simulator_link/hil_server.py logs
    ``vehicle crashed (<reason>) at t=<s> s`` when the body hits the ground too hard, flips or
    diverges; the vehicle process goes on with a motionless body), so that ``quadsil fly`` stops
    at the crash instead of flying the rest of the mission into the ground."""

    PATTERN = re.compile(r"vehicle crashed \(([a-z_]+)\) at t=([0-9.]+) s")

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pos = 0
        self._tail = ""
        self.seen: str | None = None  # "<reason> at t = <s> s (vehicle time)"

    def poll(self) -> str | None:
        if self.seen is None:
            with contextlib.suppress(OSError):
                with open(self.path, "rb") as fh:
                    fh.seek(self._pos)
                    chunk = fh.read()
                self._pos += len(chunk)
                text = self._tail + chunk.decode("utf-8", errors="replace")
                self._tail = text[-200:]
                m = self.PATTERN.search(text)
                if m:
                    self.seen = f"{m.group(1)} at t = {float(m.group(2)):.3f} s vehicle time"
        return self.seen


def _vehicle_manifest(out: Path) -> dict:
    """The vehicle's manifest in run directory ``out`` ({} if unreadable)."""
    import json

    with contextlib.suppress(OSError, ValueError):
        manifest = json.loads((out / "vehicle" / "manifest.json").read_text())
        return manifest if isinstance(manifest, dict) else {}
    return {}


def vehicle_final(out: Path) -> dict:
    """The ``"final"`` of the vehicle's manifest in run directory ``out`` ({} if unreadable)."""
    return _vehicle_manifest(out).get("final") or {}


def lockstep_account(out: Path, instance: int) -> dict | None:
    """The account of the lockstep's holder in run directory ``out``: the vehicle's gate
    (its manifest, under PX4) or the embedded autopilot's (its log's last line)."""
    from quadsil.runtime.autopilot_run import lockstep_account as autopilot_account

    gate = _vehicle_manifest(out).get("lockstep_participants")
    if gate:
        return gate
    with contextlib.suppress(OSError):
        return autopilot_account((out / "autopilot.log").read_text(errors="replace"), instance)
    return None


def run_ended(signals: list[int], result, lost: set[str], final: dict) -> str:
    """The manifest's ``"ended"``: sigint / sigterm, diverged / crashed (the vehicle's
    state), autopilot lost (its process died, PX4 exited or its link went silent), vehicle
    lost, completed, else the flight's status (failed when it never started)."""
    from quadsil.bridge.offboard.status import FlightStatus

    if signals:
        return "sigint" if signals[0] == signal.SIGINT else "sigterm"
    if final.get("crash_reason") == "diverged":
        return "diverged"
    if final.get("contact") == "crashed":
        return "crashed"
    if result is None:
        return "failed"
    if result.status in (FlightStatus.DIVERGED, FlightStatus.CRASHED, FlightStatus.COMPLETED):
        return result.status.value
    if ("autopilot" in lost or result.status is FlightStatus.LINK_LOST
            or "PX4 SITL exited" in result.reason):
        return "autopilot lost"
    if "vehicle" in lost:
        return "vehicle lost"
    return result.status.value
