"""Start and stop a real PX4 SITL build on loopback, as PX4's ``make px4_sitl none_iris`` does.

The build is named by ``QUADSIL_PX4_BUILD`` (the folder holding ``bin/px4`` and ``etc/``);
quadsil never builds PX4 (README, "Real PX4 SITL"). :func:`start_px4_sitl` runs
``px4 -d -i I -w WORKDIR BUILD/etc`` (a fresh WORKDIR: stock parameters) with airframe 10016
``none_iris`` and no ``PX4_SIM_HOSTNAME``/``PX4_SIM_HOST_ADDR``, so PX4 (ROMFS
init.d-posix/px4-rc.simulator) connects as TCP client to 127.0.0.1:4560+I in lockstep; its
MAVLink links (px4-rc.mavlink) are GCS UDP 18570+I -> 14550 and API 14580+I -> 14540+I, and
it binds its UDP ports on 0.0.0.0 (PX4's own ``Mavlink::init_udp``, see ``PX4_UDP_PORTS``).
One server per instance per machine (``/tmp/px4_lock-I``): :func:`free_instance` picks one.
The variables that would point PX4 elsewhere or change stock parameters (``PX4_SIM_*``,
``PX4_PARAM_*``) are removed unless passed explicitly. Details: docs/px4-behaviour.md.

    px4 = start_px4_sitl(instance=i, run_dir=run_dir)   # vehicle: quadsil vehicle --lockstep
    try:
        px4.wait_ready(timeout_s=120.0)                 # connected, "Ready for takeoff!"
    finally:
        px4.stop()                                      # SIGTERM, then SIGKILL, by pid
"""

from __future__ import annotations

import contextlib
import enum
import fcntl
import logging
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from quadsil.model.port_layout import api_local_port, api_remote_port, gcs_local_port, hil_port

logger = logging.getLogger(__name__)

#: Environment variable naming the PX4 SITL build directory (holding ``bin/px4`` and ``etc/``).
PX4_BUILD_ENV = "QUADSIL_PX4_BUILD"

#: PX4's per-instance server lock (``platforms/posix/src/px4/common/main.cpp``).
PX4_LOCK_FILE = "/tmp/px4_lock-{instance}"

#: Environment variables removed from PX4's environment unless given explicitly.
_SCRUBBED_ENV_PREFIXES = ("PX4_PARAM_",)
_SCRUBBED_ENV = (
    "PX4_SIM_HOSTNAME",
    "PX4_SIM_HOST_ADDR",
    "PX4_SIM_SPEED_FACTOR",
    "PX4_SIMULATOR",
    "PX4_SIM_MODEL",
    "PX4_SYS_AUTOSTART",
    "PX4_GZ_WORLD",
    "PX4_UXRCE_DDS_NS",
    "PX4_UXRCE_DDS_PORT",
    "ROS_DOMAIN_ID",
)

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


class Px4SitlError(RuntimeError):
    """PX4 SITL could not be found, started, or did not reach the state waited for."""


class Px4Airframe(enum.Enum):
    """PX4 airframes quadsil's vehicles stand in for: value = (SYS_AUTOSTART, PX4_SIM_MODEL)."""

    #: PX4's generic Iris (airframe 10016 ``none_iris``): quadsil's ``iris`` vehicle.
    IRIS = (10016, "none_iris")

    @property
    def autostart(self) -> int:
        return self.value[0]

    @property
    def sim_model(self) -> str:
        return self.value[1]

    @classmethod
    def for_vehicle(cls, name: str) -> Px4Airframe:
        """The PX4 airframe for a quadsil airframe name (``iris``)."""
        try:
            return {"iris": cls.IRIS}[name.lower()]
        except KeyError:
            raise Px4SitlError(
                f"no PX4 airframe for quadsil airframe {name!r} (known: iris)"
            ) from None


class Px4Marker(enum.Enum):
    """Lines of PX4's console output that mark progress (regular expressions)."""

    #: ``simulator_mavlink`` connected to the vehicle's HIL port.
    SIMULATOR_CONNECTED = r"Simulator connected on TCP port"
    #: The startup script ``rcS`` finished (all modules started).
    STARTUP_DONE = r"Startup script returned successfully"
    #: Commander: estimator initialised and preflight checks pass.
    READY_FOR_TAKEOFF = r"Ready for takeoff"


def px4_udp_ports(instance: int) -> dict[str, int]:
    """The UDP ports PX4 instance ``instance`` binds (``px4-rc.mavlink``), by link name."""
    return {
        "gcs": gcs_local_port(instance),
        "api": api_local_port(instance),
        "payload": 14280 + instance,
        "gimbal": 13030 + instance,
    }


@dataclass(frozen=True)
class Px4Build:
    """A PX4 SITL build directory (``build/px4_sitl_default``)."""

    root: Path

    @property
    def binary(self) -> Path:
        return self.root / "bin" / "px4"

    @property
    def etc(self) -> Path:
        return self.root / "etc"

    @classmethod
    def locate(cls, path: str | os.PathLike[str]) -> Px4Build:
        """Check that ``path`` is a PX4 SITL build directory; raise :class:`Px4SitlError`."""
        build = cls(Path(path).expanduser().resolve())
        problems = []
        if not build.root.is_dir():
            problems.append("it is not a directory")
        else:
            if not (build.binary.is_file() and os.access(build.binary, os.X_OK)):
                problems.append(f"{build.binary} is missing or not executable")
            if not (build.etc / "init.d-posix" / "rcS").is_file():
                problems.append(f"{build.etc}/init.d-posix/rcS is missing")
        if problems:
            raise Px4SitlError(
                f"{PX4_BUILD_ENV}={path} is not a PX4 SITL build directory (the one holding "
                f"bin/px4 and etc/, e.g. PX4-Autopilot/build/px4_sitl_default): "
                + "; ".join(problems)
            )
        return build

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> Px4Build:
        """The build named by ``QUADSIL_PX4_BUILD``; raise :class:`Px4SitlError` if unset/wrong."""
        env = os.environ if environ is None else environ
        value = env.get(PX4_BUILD_ENV, "").strip()
        if not value:
            raise Px4SitlError(
                f"{PX4_BUILD_ENV} is not set: set it to a PX4 SITL build directory "
                "(the one holding bin/px4 and etc/, e.g. PX4-Autopilot/build/px4_sitl_default)"
            )
        return cls.locate(value)

    def airframe_file(self, airframe: Px4Airframe) -> Path:
        return (
            self.etc / "init.d-posix" / "airframes" / f"{airframe.autostart}_{airframe.sim_model}"
        )


@dataclass
class Px4SitlConfig:
    """How to start one PX4 SITL instance.

    ``params`` are set through PX4's ``PX4_PARAM_<name>`` mechanism (rcS applies them after the
    airframe defaults); leave it empty for stock parameters. ``run_dir`` keeps PX4's working
    directory (``px4-<i>/``) and console log (``px4-<i>.log``) there; without it both go to a
    temporary directory that :meth:`Px4Sitl.stop` removes unless ``keep_workdir``.
    """

    instance: int = 0
    airframe: Px4Airframe = Px4Airframe.IRIS
    run_dir: Path | None = None
    params: Mapping[str, float | int] = field(default_factory=dict)
    extra_env: Mapping[str, str] = field(default_factory=dict)
    keep_workdir: bool = False
    #: Start from PX4's stock parameters even if the working directory holds saved ones.
    fresh_params: bool = True

    def __post_init__(self) -> None:
        # PX4 runs in its working directory and creates ``-w`` from there: a relative run
        # directory would be taken relative to itself
        if self.run_dir is not None:
            self.run_dir = Path(self.run_dir).resolve()


def _lock_held(instance: int) -> bool:
    """True if a PX4 server holds its instance lock (the check PX4 itself makes)."""
    path = PX4_LOCK_FILE.format(instance=instance)
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return False
    try:
        try:
            fcntl.lockf(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return True
        fcntl.lockf(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def _udp_port_busy(port: int) -> bool:
    """True if some socket already holds UDP ``port`` (PX4 binds it on 0.0.0.0)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


def _tcp_port_busy(port: int) -> bool:
    """True if some socket already listens on (or holds) TCP 127.0.0.1:``port``."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


def instance_is_free(instance: int) -> bool:
    """True if nothing on this machine uses instance ``instance``'s PX4 lock or ports.

    Checks PX4's server lock, the UDP ports PX4 binds, the API port a client binds (14540+i)
    and the vehicle's HIL port (TCP 4560+i).
    """
    if _lock_held(instance):
        return False
    udp = [*px4_udp_ports(instance).values(), api_remote_port(instance)]
    return not any(_udp_port_busy(p) for p in udp) and not _tcp_port_busy(hil_port(instance))


def free_instance(preferred: int = 0, limit: int = 10) -> int:
    """The first instance from ``preferred`` on (at most ``limit`` tried) that is free."""
    for i in range(preferred, preferred + limit):
        if instance_is_free(i):
            return i
    raise Px4SitlError(
        f"no free PX4 SITL instance in {preferred}..{preferred + limit - 1}: "
        "other PX4 or vehicle processes hold their ports"
    )


class Px4Sitl:
    """One running PX4 SITL process: start it, wait on its console, stop it by pid."""

    def __init__(self, build: Px4Build, config: Px4SitlConfig | None = None) -> None:
        self.build = build
        self.config = config or Px4SitlConfig()
        self.process: subprocess.Popen[bytes] | None = None
        self.workdir: Path | None = None
        self.log_path: Path | None = None
        self._tempdir: Path | None = None
        self._log_file = None
        self._log_pos = 0
        self._log_text = ""
        self.started_wall_s: float | None = None

    # ------------------------------------------------------------------ start / stop

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process else None

    def command(self) -> list[str]:
        """The command line PX4 is started with (its working directory set with ``-w``)."""
        assert self.workdir is not None
        return [
            str(self.build.binary),
            "-d",
            "-i",
            str(self.config.instance),
            "-w",
            str(self.workdir),
            str(self.build.etc),
        ]

    def environment(self) -> dict[str, str]:
        """PX4's environment: ours minus redirections, plus airframe and explicit params."""
        env = {
            k: v
            for k, v in os.environ.items()
            if k not in _SCRUBBED_ENV and not k.startswith(_SCRUBBED_ENV_PREFIXES)
        }
        env["PX4_SYS_AUTOSTART"] = str(self.config.airframe.autostart)
        env["PX4_SIM_MODEL"] = self.config.airframe.sim_model
        for name, value in self.config.params.items():
            env[f"PX4_PARAM_{name}"] = str(value)
        env.update(self.config.extra_env)
        return env

    def _check_free(self) -> None:
        i = self.config.instance
        if i < 0:
            raise Px4SitlError(f"PX4 instance must be >= 0, got {i}")
        if _lock_held(i):
            raise Px4SitlError(
                f"a PX4 server for instance {i} is already running on this machine "
                f"({PX4_LOCK_FILE.format(instance=i)} is locked); stop it or use another instance"
            )
        busy = {name: p for name, p in px4_udp_ports(i).items() if _udp_port_busy(p)}
        if busy:
            raise Px4SitlError(
                f"UDP ports PX4 instance {i} needs are in use: "
                + ", ".join(f"{n} {p}" for n, p in busy.items())
            )
        if not self.build.airframe_file(self.config.airframe).is_file():
            raise Px4SitlError(
                f"this PX4 build has no airframe {self.build.airframe_file(self.config.airframe)}"
            )

    def start(self) -> Px4Sitl:
        """Start PX4; it then connects to the vehicle on TCP 127.0.0.1:4560+i by itself."""
        if self.process is not None:
            raise Px4SitlError("PX4 already started by this handle")
        self._check_free()
        i = self.config.instance
        if self.config.run_dir is not None:
            base = Path(self.config.run_dir)
            base.mkdir(parents=True, exist_ok=True)
            self.workdir = base / f"px4-{i}"
            self.log_path = base / f"px4-{i}.log"
        else:
            self._tempdir = Path(tempfile.mkdtemp(prefix=f"quadsil-px4-{i}-"))
            self.workdir = self._tempdir / "rootfs"
            self.log_path = self._tempdir / "px4.log"
        self.workdir.mkdir(parents=True, exist_ok=True)
        if self.config.fresh_params:
            for name in ("parameters.bson", "parameters_backup.bson"):
                (self.workdir / name).unlink(missing_ok=True)
        self._log_file = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        cmd = self.command()
        logger.info("starting PX4 SITL instance %d: %s (log %s)", i, " ".join(cmd), self.log_path)
        self.process = subprocess.Popen(
            cmd,
            cwd=self.workdir,
            env=self.environment(),
            stdin=subprocess.DEVNULL,
            stdout=self._log_file,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.started_wall_s = time.monotonic()
        return self

    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def stop(self, term_timeout_s: float = 5.0) -> int | None:
        """Stop PX4 by pid: SIGTERM, then SIGKILL after ``term_timeout_s``. Returns its exit code.

        In lockstep PX4 may not finish its shutdown once the simulator is gone (its clock is
        frozen), so SIGKILL is the normal end in that case.
        """
        proc = self.process
        code = None
        if proc is not None:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(timeout=term_timeout_s)
                except subprocess.TimeoutExpired:
                    logger.info(
                        "PX4 (pid %d) ignored SIGTERM for %.1f s; SIGKILL", proc.pid, term_timeout_s
                    )
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(proc.pid, signal.SIGKILL)
                    proc.wait(timeout=10.0)
            code = proc.returncode
            logger.info("PX4 (pid %d) exited with %s", proc.pid, code)
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        if self._tempdir is not None and not self.config.keep_workdir:
            shutil.rmtree(self._tempdir, ignore_errors=True)
            self._tempdir = None
        return code

    def __enter__(self) -> Px4Sitl:
        if self.process is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ console output

    def log_text(self) -> str:
        """PX4's console output so far (ANSI colours removed)."""
        if self.log_path is not None and self.log_path.exists():
            with open(self.log_path, "rb") as f:
                f.seek(self._log_pos)
                chunk = f.read()
            self._log_pos += len(chunk)
            self._log_text += _ANSI.sub("", chunk.decode("utf-8", errors="replace"))
        return self._log_text

    def log_tail(self, lines: int = 30) -> str:
        return "\n".join(self.log_text().splitlines()[-lines:])

    def wait_for(self, marker: Px4Marker | str, timeout_s: float) -> str:
        """Wait (bounded, wall clock) until PX4 prints ``marker``; return the matching line.

        Raises :class:`Px4SitlError` with the end of PX4's console output if PX4 exits or the
        timeout passes first.
        """
        pattern = re.compile(marker.value if isinstance(marker, Px4Marker) else marker)
        name = marker.name if isinstance(marker, Px4Marker) else marker
        if self.process is None:
            raise Px4SitlError("PX4 was not started")
        deadline = time.monotonic() + timeout_s
        while True:
            for line in self.log_text().splitlines():
                if pattern.search(line):
                    return line
            if self.process.poll() is not None:
                raise Px4SitlError(
                    f"PX4 exited with code {self.process.returncode} before {name}; "
                    f"last output:\n{self.log_tail()}"
                )
            if time.monotonic() > deadline:
                raise Px4SitlError(
                    f"PX4 did not reach {name} within {timeout_s:.0f} s; "
                    f"last output:\n{self.log_tail()}"
                )
            time.sleep(0.05)

    def wait_started(self, timeout_s: float = 120.0) -> None:
        """Wait until PX4 is connected to the vehicle and its startup script has run (every
        module started); whether it is ready to arm is then for the MAVLink client to see
        (SYS_STATUS pre-arm bit, "Preflight Fail" STATUSTEXTs)."""
        self.wait_for(Px4Marker.SIMULATOR_CONNECTED, timeout_s)
        self.wait_for(Px4Marker.STARTUP_DONE, timeout_s)

    def wait_ready(self, timeout_s: float = 120.0) -> None:
        """Wait until PX4 is connected, has started every module and is ready for takeoff."""
        self.wait_started(timeout_s)
        self.wait_for(Px4Marker.READY_FOR_TAKEOFF, timeout_s)


def airframe_params(name: str) -> dict[str, float]:
    """The PX4 parameters a PX4 airframe file for quadsil airframe ``name`` would set:
    ``MPC_THR_HOVER``, the normalised command that holds the airframe in hover (PX4's
    ``none_iris`` leaves it at 0.5; quadsil's iris hovers at 0.705)."""
    from quadsil.vehicle.flight_vehicle import flight_airframe

    return {"MPC_THR_HOVER": round(float(flight_airframe(name).hover_command()), 4)}


def start_px4_sitl(
    instance: int = 0,
    airframe: str | Px4Airframe = Px4Airframe.IRIS,
    run_dir: str | os.PathLike[str] | None = None,
    build: Px4Build | None = None,
    **config: object,
) -> Px4Sitl:
    """Start PX4 SITL from ``QUADSIL_PX4_BUILD`` (or ``build``) for instance ``instance``.

    With a quadsil airframe name, PX4 gets that airframe's parameters
    (:func:`airframe_params`) under the caller's ``params``."""
    if isinstance(airframe, Px4Airframe):
        frame = airframe
    else:
        frame = Px4Airframe.for_vehicle(airframe)
        given = config.pop("params", None) or {}
        config["params"] = {**airframe_params(airframe), **given}  # type: ignore[dict-item]
    cfg = Px4SitlConfig(
        instance=instance,
        airframe=frame,
        run_dir=Path(run_dir) if run_dir is not None else None,
        **config,  # type: ignore[arg-type]
    )
    return Px4Sitl(build or Px4Build.from_env(), cfg).start()
