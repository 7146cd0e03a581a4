"""One vehicle's run from ``quadsil vehicle`` arguments: the vehicle, its HIL server, its run
directory with the time series and manifest, its Zenoh telemetry and the fault watch.

``quadsil vehicle`` runs one (quadsil/commands/vehicle.py, whose docstring says what the run
directory holds); ``quadsil up --per-process K`` hosts K in one process
(quadsil/runtime/swarm_host.py), each built by the same :class:`VehicleRun` from the same
options (:func:`add_vehicle_arguments`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime as _dt
import enum
import json
import logging
import math
import os
import struct
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from quadsil.runtime.errors import UsageError
from quadsil.runtime.instance_ports import instance_number
from quadsil.runtime.rundir import versions
from quadsil.runtime.zenoh_options import add_zenoh_argument, telemetry_rates
from quadsil.vehicle.ground import ContactState, CrashReason

log = logging.getLogger(__name__)

STEP_COLUMNS = (
    "time_usec",
    "px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
    "rotor0", "rotor1", "rotor2", "rotor3", "contact",
    "acc_x_flu", "acc_y_flu", "acc_z_flu", "gyro_x_flu", "gyro_y_flu", "gyro_z_flu",
    "cmd0", "cmd1", "cmd2", "cmd3", "armed",
)
MAG_COLUMNS = ("time_usec", "mag_x_flu", "mag_y_flu", "mag_z_flu")
BARO_COLUMNS = ("time_usec", "pressure_pa", "temperature_c", "pressure_alt_m")
GPS_COLUMNS = ("time_usec", "e", "n", "u", "ve", "vn", "vu", "eph", "epv", "fix", "sats")
_AIRBORNE, _LANDED = ContactState.AIRBORNE, ContactState.LANDED  # step codes 0, 1 (crashed 2)
#: Zenoh topics the vehicle does not publish (the autopilot and offboard node do).
VEHICLE_ONLY_RATES = {"state": 0.0, "status": 0.0, "reference": 0.0, "setpoint": 0.0,
                      "tracking": 0.0}


class _Table:
    """Rows buffered in a preallocated array, written as numbered npz chunks. A row goes in
    by ``struct``'s packing of its values as float64 straight into the array's memory: the
    doubles numpy's assignment of the row stores, for less (``quadsil bench step``)."""

    def __init__(self, out_dir: Path, name: str, columns: tuple[str, ...], rows: int) -> None:
        self.out_dir, self.name, self.columns = out_dir, name, columns
        self.buf = np.zeros((rows, len(columns)))
        self._bytes = memoryview(self.buf).cast("B")
        row_format = struct.Struct(f"={len(columns)}d")  # native, as the array
        self._pack_into, self._row_size = row_format.pack_into, row_format.size
        self.n = 0
        self.chunk = 0
        self.error: str | None = None  # set once a chunk could not be written

    def add(self, row) -> None:
        """One row: a sequence of ``len(columns)`` numbers."""
        if self.error is not None:
            return
        self._pack_into(self._bytes, self.n * self._row_size, *row)
        self.n += 1
        if self.n == len(self.buf):
            self.flush()

    def flush(self) -> None:
        """Write the chunk and start the next one."""
        if self._write():
            self.chunk += 1
            self.n = 0

    def checkpoint(self) -> None:
        """Write the rows so far to the chunk being filled (rewritten as it grows: a reader
        sees every chunk whole, the last one up to this call)."""
        self._write()

    def _write(self) -> bool:
        if self.n == 0 or self.error is not None:
            return False
        path = self.out_dir / f"{self.name}_{self.chunk:05d}.npz"
        tmp = path.with_name("." + path.name + ".tmp")
        try:
            with open(tmp, "wb") as fh:  # complete file or none (rename); no fsync in the loop
                np.savez(fh, data=self.buf[: self.n], columns=np.array(self.columns))
            os.replace(tmp, path)
        except OSError as exc:  # e.g. ENOSPC: the flight must go on without the log
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
            self.error = f"{path.name}: {exc.strerror or exc}"
            log.error("vehicle log: cannot write %s (%s); %s recording stops here, the flight "
                      "goes on", path, exc.strerror or exc, self.name)
            self.n = 0
            return False
        return True


#: Wall seconds between rewrites of the chunks being filled (module doc).
CHECKPOINT_S = 1.0
#: Steps between looks at the wall clock for the checkpoint.
CHECKPOINT_CHECK_STEPS = 250


class RunRecorder:
    """The HIL server's step hook that logs truth, sensors and commands."""

    def __init__(self, out_dir: Path, vehicle, chunk_rows: int = 2500,
                 checkpoint_s: float = CHECKPOINT_S) -> None:
        self.vehicle = vehicle
        self.checkpoint_s = checkpoint_s
        self._next_checkpoint = time.monotonic() + checkpoint_s
        self._calls = 0
        self.steps = _Table(out_dir, "steps", STEP_COLUMNS, chunk_rows)
        self.mag = _Table(out_dir, "mag", MAG_COLUMNS, chunk_rows)
        self.baro = _Table(out_dir, "baro", BARO_COLUMNS, chunk_rows)
        self.gps = _Table(out_dir, "gps", GPS_COLUMNS, chunk_rows)

    def __call__(self, time_usec: int, frame, commands, armed: bool) -> None:
        v = self.vehicle
        imu = frame.imu
        a = imu.accel_flu_m_s2 if imu is not None else (np.nan,) * 3
        g = imu.gyro_flu_rad_s if imu is not None else (np.nan,) * 3
        w = v.rotors.speed_rad_s.tolist()
        state = v.ground.state  # its code by identity (an Enum's hash and value are slow)
        contact = 0 if state is _AIRBORNE else (1 if state is _LANDED else 2)
        self.steps.add(
            (time_usec, *v.body.x, w[0], w[1], w[2], w[3], contact,
             *a, *g, commands[0], commands[1], commands[2], commands[3], float(armed))
        )
        if frame.mag is not None:
            self.mag.add((time_usec, *frame.mag.field_flu_gauss))
        if frame.baro is not None:
            b = frame.baro
            self.baro.add((time_usec, b.pressure_pa, b.temperature_c, b.pressure_alt_m))
        if frame.gps is not None:
            f = frame.gps
            self.gps.add((time_usec, *f.pos_enu_m, *f.vel_enu_m_s, f.eph_m, f.epv_m,
                          f.fix_type, f.satellites))
        self._calls += 1
        if self._calls % CHECKPOINT_CHECK_STEPS == 0:
            now = time.monotonic()
            if now >= self._next_checkpoint:
                self._next_checkpoint = now + self.checkpoint_s
                for t in (self.steps, self.mag, self.baro, self.gps):
                    t.checkpoint()

    def flush(self) -> None:
        for t in (self.steps, self.mag, self.baro, self.gps):
            t.flush()

    def errors(self) -> list[str]:
        """The write errors that stopped recording (one per table at most)."""
        return [t.error for t in (self.steps, self.mag, self.baro, self.gps) if t.error]


_DIVERGED = CrashReason.DIVERGED


class FaultWatch:
    """The step hook around the recorder: ends the run on a diverged state, and the
    ``--inject-nan-at`` fault injection (module doc)."""

    def __init__(self, vehicle, stop: Callable[[], None], inner=None,
                 inject_nan_at_s: float | None = None) -> None:
        self.vehicle = vehicle
        self.stop = stop
        self.inner = inner
        self.inject_usec = None if inject_nan_at_s is None else int(round(inject_nan_at_s * 1e6))
        self.injected = False
        self.diverged = False

    def __call__(self, time_usec: int, frame, commands, armed: bool) -> None:
        if self.inner is not None:
            self.inner(time_usec, frame, commands, armed)
        v = self.vehicle
        if v.crash_reason is _DIVERGED:
            if not self.diverged:
                self.diverged = True
                log.error("vehicle state diverged (not finite or beyond limits) at t=%.3f s: "
                          "the run stops", v.time_s)
                self.stop()
            return
        if self.inject_usec is not None and not self.injected and time_usec >= self.inject_usec:
            self.injected = True
            log.warning("fault injection: vehicle state set to NaN at t=%.3f s", v.time_s)
            x = v.body.x
            for k in range(len(x)):
                x[k] = math.nan


def _jsonable(obj):
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return obj.name if isinstance(obj.value, int) else obj.value
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    return obj


def _write_text(path: Path, text: str) -> None:
    """``text`` to ``path`` atomically (written beside it, then renamed over it)."""
    tmp = path.with_name("." + path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _write_json(path: Path, obj) -> None:
    _write_text(path, json.dumps(_jsonable(obj), indent=2) + "\n")


def _write_deadline_report(path: Path, stats: dict) -> None:
    """The deadline report (quadsil/bridge/deadlines.py ``to_json``, plain JSON values),
    rewritten every second between two real-time steps: on one line, which json writes in
    C (with an indent it runs its Python encoder)."""
    _write_text(path, json.dumps(stats) + "\n")


def _parse_home(text: str):
    from quadsil.vehicle.flight_vehicle import Home

    parts = text.split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise UsageError(f"--home wants LAT,LON,ALT in degrees and metres, got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and -500 < alt < 10000):
        raise UsageError(f"--home {text!r} is out of range")
    return Home(lat, lon, alt)


def _parse_utc(text: str | None) -> int | None:
    if text is None:
        return None
    if text == "now":
        return int(_dt.datetime.now(_dt.UTC).timestamp() * 1e6)
    try:
        when = _dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise UsageError(f"--utc-start wants 'now' or an ISO time, got {text!r}") from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.UTC)
    return int(when.timestamp() * 1e6)


def add_vehicle_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``quadsil vehicle`` (one spelling wherever a vehicle is started)."""
    from quadsil.vehicle.flight_vehicle import FLIGHT_AIRFRAMES

    p.add_argument("--airframe", choices=FLIGHT_AIRFRAMES, default="iris",
                   help="the airframe flown (default iris)")
    p.add_argument("--instance", type=instance_number, default=0,
                   help="vehicle instance i, 0..99: TCP port 4560+i (default 0)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep",
                      help="one physics step per actuator answer (default)")
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                      help="step on the wall clock")
    p.set_defaults(mode="lockstep")
    p.add_argument("--speed", type=float, default=1.0,
                   help="real-time factor for --realtime and for lockstep boot pacing")
    p.add_argument("--disturbance", metavar="SPEC", default=None,
                   help="disturbance spec (e.g. 'paper', 'x=harmonic:0.3:5,z=step:-0.5@8')")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the sensor noise (default 0)")
    p.add_argument("--home", metavar="LAT,LON,ALT", default=None,
                   help="home position (default PX4's Zurich home 47.397742,8.545594,488)")
    p.add_argument("--out", metavar="DIR", type=Path, default=None,
                   help="run directory (default runs/vehicle-<instance>-<UTC time>)")
    p.add_argument("--port", type=int, default=None,
                   help="TCP port (default 4560+instance; 0: any free port, printed)")
    p.add_argument("--utc-start", default=None,
                   help="UTC of t=0 for HIL_GPS: 'now' or ISO time (lockstep default "
                        "2026-01-01T00:00:00Z, so runs repeat; realtime default now)")
    p.add_argument("--stall-timeout", type=float, default=1.0,
                   help="seconds without an actuator answer before a lockstep stall report")
    p.add_argument("--max-steps", type=int, default=None, help="stop after N physics steps")
    p.add_argument("--pace", type=float, default=None, metavar="N",
                   help="lockstep: at most N x real time once the autopilot answers (PX4 SITL "
                        "paces nothing itself; quadsil fly --autopilot px4 sets it)")
    p.add_argument("--hold-on-crash", action="store_true",
                   help="lockstep: after a crash, step no more until stopped (the run's "
                        "simulated time ends at the crash; quadsil fly sets it)")
    p.add_argument("--participants", action="store_true",
                   help="lockstep: let programs join the lockstep on UDP 127.0.0.1 at the HIL "
                        "port's number and hold each step until they answered "
                        "(docs/lockstep-participants.md; quadsil fly --autopilot px4 sets it)")
    p.add_argument("--quiet-boot", type=float, default=0.0, metavar="S",
                   help="lockstep: for the first S simulated seconds move the clock in 0.1 s "
                        "leaps (HIL_SENSOR with no sensor group) at real-time pace and send "
                        "no sensor data, so a booting PX4 sees its first sample at S whatever "
                        "its boot took (quadsil fly --autopilot px4 sets it)")
    p.add_argument("--no-log", action="store_true",
                   help="record no time series; without --out, write no run directory at all")
    p.add_argument("--inject-nan-at", type=float, default=None, metavar="S",
                   help="fault injection (tests): set the vehicle's state to NaN at S s of "
                        f"simulated time; the run then stops as diverged (default: "
                        f"${INJECT_NAN_ENV} if set)")
    p.add_argument("--deadline-report", metavar="FILE", type=Path, default=None,
                   help="--realtime: write the deadline statistics (JSON, schema "
                        "quadsil.deadlines/1) to FILE every second and at exit")
    add_zenoh_argument(p)


#: Environment variable giving ``--inject-nan-at`` its default (module doc).
INJECT_NAN_ENV = "QUADSIL_INJECT_NAN_AT"


def _env_float(name: str) -> float | None:
    text = os.environ.get(name)
    if not text:
        return None
    try:
        return float(text)
    except ValueError:
        raise UsageError(f"${name} wants a number of seconds, got {text!r}") from None


class VehicleRun:
    """One vehicle's run around its HIL server, from ``quadsil vehicle`` arguments: the
    vehicle, the server, the run directory with its logs and manifest (module doc), the Zenoh
    telemetry on ``session`` (shared by the vehicles of one process) and the fault watch.
    ``quadsil vehicle`` runs one; ``quadsil up --per-process K`` hosts K in one process
    (quadsil/runtime/swarm_host.py)."""

    def __init__(self, args: argparse.Namespace, session=None) -> None:
        from quadsil.bridge.simulator_link.hil_server import ClockMode, HilConfig, HilServer
        from quadsil.vehicle.flight_vehicle import (
            FlightVehicle,
            FlightVehicleConfig,
            Home,
            flight_airframe,
        )

        check_vehicle_args(args)
        home = _parse_home(args.home) if args.home else Home()
        disturbance = None
        if args.disturbance:
            from quadsil.vehicle.disturbances import DisturbanceSpecError, parse_disturbance_spec

            try:
                disturbance = parse_disturbance_spec(args.disturbance)
            except DisturbanceSpecError as exc:
                raise UsageError(str(exc)) from None
        airframe = flight_airframe(args.airframe)
        vcfg = FlightVehicleConfig(airframe=airframe, seed=args.seed, home=home)
        self.vehicle = vehicle = FlightVehicle(vcfg, disturbance=disturbance)
        hcfg = HilConfig(
            instance=args.instance,
            port=args.port,
            mode=ClockMode(args.mode),
            speed=args.speed,
            stall_timeout_s=args.stall_timeout,
            utc_start_usec=_parse_utc(args.utc_start),
            max_steps=args.max_steps,
            hold_on_crash=args.hold_on_crash,
            lockstep_pace=args.pace or 0.0,
            participants=args.participants,
            quiet_boot_usec=int(round(args.quiet_boot * 1e6)),
        )
        rates = telemetry_rates(args, VEHICLE_ONLY_RATES) if session is not None else None
        out = args.out
        if out is None:
            stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
            out = Path("runs") / f"vehicle-{args.instance}-{stamp}"
        self.out = out
        # --no-log without --out: no run directory at all (``quadsil up`` without --out)
        self.keep_dir = args.out is not None or not args.no_log
        if self.keep_dir:
            out.mkdir(parents=True, exist_ok=True)
        self.recorder = recorder = None if args.no_log else RunRecorder(out, vehicle)
        hook, self.publisher = recorder, None
        if session is not None:
            from quadsil.bridge.zenoh.telemetry import TelemetryPublisher
            from quadsil.bridge.zenoh.telemetry_schema import vehicle_name
            from quadsil.bridge.zenoh.telemetry_sources import chain, vehicle_step_hook

            # the vehicle knows truth and the commands it applies; the rest is the autopilot's
            self.publisher = TelemetryPublisher(session, vehicle_name(args.instance), rates)
            hook = chain(recorder, vehicle_step_hook(self.publisher, vehicle))
        self.server = server = HilServer(vehicle, hcfg)
        self.watch = FaultWatch(vehicle, server.stop, hook, args.inject_nan_at)
        server.on_step = self.watch
        self.realtime = hcfg.mode is ClockMode.REALTIME
        self.deadline_report = args.deadline_report if self.realtime else None
        if self.deadline_report is not None:
            server.on_deadline_report = lambda stats: _write_deadline_report(
                self.deadline_report, stats)
        self.stopped_by: list[str] = []
        manifest = {
            "schema": "quadsil.vehicle.manifest/1",
            # a vehicle of a swarm host: the command that would run it alone
            "command": ["quadsil", *getattr(args, "argv", sys.argv[1:])],
            "airframe": airframe,
            "vehicle": vcfg,
            "seed": args.seed,
            "instance": args.instance,
            "mode": args.mode,
            "speed": args.speed,
            "port": hcfg.tcp_port,
            "home": home,
            "disturbance": args.disturbance,
            "inject_nan_at_s": args.inject_nan_at,
            "ended": "running",
            "utc_start_usec": server.utc_start_usec,
            "hil_step_us": server.step_us,
            "versions": _versions(),
            "started_utc": _dt.datetime.now(_dt.UTC).isoformat(),
            "logs": {"steps": STEP_COLUMNS, "mag": MAG_COLUMNS, "baro": BARO_COLUMNS,
                     "gps": GPS_COLUMNS} if recorder else None,
        }
        self.manifest = manifest
        _save_manifest(out, manifest, self.keep_dir)

    def bind(self) -> None:
        """Listen on the HIL port; a port taken is a one-line UsageError, and the manifest
        says so."""
        server, manifest = self.server, self.manifest
        try:
            server.bind()
        except OSError as exc:
            reason = (f"cannot listen on 127.0.0.1:{manifest['port']}: {exc.strerror or exc} "
                      "(another quadsil vehicle, up or fly?); try another --instance or --port")
            manifest.update(ended="failed to start", reason=reason,
                            ended_utc=_dt.datetime.now(_dt.UTC).isoformat())
            with contextlib.suppress(OSError):
                _save_manifest(self.out, manifest, self.keep_dir)
            if self.recorder is not None:
                self.recorder.flush()
            raise UsageError(reason) from None
        if server.port != manifest["port"]:  # --port 0: the port the kernel gave
            manifest["port"] = server.port
            _save_manifest(self.out, manifest, self.keep_dir)

    def where(self) -> str:
        """The run directory, in words, for the start line."""
        return f"run directory {self.out}" if self.keep_dir else "no run directory (--no-log)"

    def finish(self, result) -> None:
        """The end of the run (``result``: the server's ServerStop, None when its link
        failed): logs flushed, the manifest's end written, the telemetry closed."""
        from quadsil.bridge.deadlines import summary

        server, vehicle, manifest = self.server, self.vehicle, self.manifest
        recorder = self.recorder
        if recorder is not None:
            recorder.flush()
        manifest["ended"] = ("diverged" if self.watch.diverged
                             else result.value if result is not None else "crashed")
        manifest["reason"] = _end_reason(manifest["ended"], self.stopped_by, vehicle)
        manifest["ended_utc"] = _dt.datetime.now(_dt.UTC).isoformat()
        manifest["stats"] = server.stats
        if server.gate is not None:  # holds and misses of the lockstep participants
            manifest["lockstep_participants"] = server.gate.summary()
        if self.realtime:  # missed deadlines (bridge/deadlines.py)
            deadlines = server.deadlines.to_json()
            manifest["deadlines"] = summary(deadlines)
            if self.deadline_report is not None:
                with contextlib.suppress(OSError):
                    _write_deadline_report(self.deadline_report, deadlines)
        manifest["final"] = {
            "time_s": vehicle.time_s,
            "contact": vehicle.contact.value,
            "crash_reason": vehicle.crash_reason.value,
            "log_errors": recorder.errors() if recorder is not None else [],
        }
        try:
            _save_manifest(self.out, manifest, self.keep_dir)
        except OSError as exc:  # a full disk: the manifest of the start stays
            log.error("cannot write %s: %s", self.out / "manifest.json", exc.strerror or exc)
        if self.publisher is not None:
            self.publisher.close()

    def print_summary(self, name: str = "quadsil vehicle") -> None:
        """The end of the run in a line (and the deadlines in real time) on stdout."""
        from quadsil.bridge.deadlines import format_summary

        st, manifest = self.server.stats, self.manifest
        with contextlib.suppress(OSError):  # stdout may be a file on a full disk
            print(f"{name}: {manifest['ended']} after {st.steps} steps "
                  f"({self.vehicle.time_s:.3f} s), {st.connections} connection(s), "
                  f"{st.answers} answers, {st.stalls} stalls, {st.bad_frames} bad frames",
                  flush=True)
            if self.realtime:
                print("quadsil " + format_summary(name.removeprefix("quadsil "),
                                                  manifest["deadlines"]), flush=True)


def check_vehicle_args(args: argparse.Namespace) -> None:
    """One-line UsageErrors for values ``quadsil vehicle`` cannot run with."""
    if not args.speed > 0:
        raise UsageError("--speed must be positive")
    if args.pace is not None and not (args.pace > 0 and math.isfinite(args.pace)):
        raise UsageError("--pace must be a positive real-time factor")
    if args.max_steps is not None and args.max_steps < 1:
        raise UsageError("--max-steps must be at least 1")
    if not (args.quiet_boot >= 0 and math.isfinite(args.quiet_boot)):
        raise UsageError("--quiet-boot wants a time >= 0 in seconds (0: none)")
    if args.inject_nan_at is None:
        args.inject_nan_at = _env_float(INJECT_NAN_ENV)
    if args.inject_nan_at is not None and not (args.inject_nan_at >= 0
                                               and math.isfinite(args.inject_nan_at)):
        raise UsageError("--inject-nan-at wants a time >= 0 in seconds")


def _end_reason(ended: str, stopped_by: list[str], vehicle) -> str:
    """The manifest's ``reason``: why the run ended, in words."""
    if ended == "diverged":
        return f"the state diverged ({vehicle.crash_reason.value})"
    if ended == "max_steps":
        return "--max-steps reached"
    if ended == "crashed":
        return "the simulator link failed (see the log)"
    return f"stopped by {stopped_by[0]}" if stopped_by else "stopped"


def _save_manifest(out: Path, manifest: dict, keep_dir: bool) -> None:
    """The run's manifest.json, when the run keeps a directory (see ``--no-log``)."""
    if keep_dir:
        _write_json(out / "manifest.json", manifest)


def _versions() -> dict:
    import pymavlink

    return {**versions(), "pymavlink": getattr(pymavlink, "__version__", "unknown")}
