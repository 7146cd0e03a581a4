"""The autopilot process loop: HIL client + flight core + MAVLink endpoint.

One thread: wait for HIL messages; on every id-0 HIL_SENSOR step the core at that
time_usec (the autopilot clock), answer with exactly one HIL_ACTUATOR_CONTROLS, then poll
the MAVLink endpoint every ``ENDPOINT_PERIOD_US`` of autopilot time (every step with the offboard
lockstep, so that ODOMETRY reaches 250 Hz) after the answer, so that the vehicle integrates
its step while we serve the ground links. While no sensors come (before the simulator
connects, or when it stalls) the endpoint is still polled so clients get answers; its clock
then stands still, as PX4's does in lockstep.

A lost simulator link (the vehicle closed it or died) is announced on the ground links
(STATUSTEXT "Simulator link lost, reconnecting", critical) and the process reconnects; in
lockstep the vehicle's time stands still meanwhile, so nothing of the flight happens without
the autopilot. Once connected again: "Simulator link restored" and the flight goes on.
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

from quadsil.autopilot.flight.commander import Severity
from quadsil.autopilot.flight.core import FlightCore
from quadsil.autopilot.flight.estimator import GpsSample
from quadsil.bridge.simulator_link.hil_client import HilClient
from quadsil.bridge.wall_pace import WallPace
from quadsil.model import port_layout

log = logging.getLogger(__name__)

ACCEL_BITS = 0b111
GYRO_BITS = 0b111000
MAG_BITS = 0b111000000
BARO_BIT = 1 << 9
TEMPERATURE_BIT = 1 << 12
#: The MAVLink endpoint is polled every this many microseconds of autopilot time (every
#: second 250 Hz step). PX4's MAVLink module also runs its own loop (a few ms per turn)
#: rather than once per IMU sample; 125 Hz is above every default stream rate (50 Hz max)
#: and halves the endpoint's share of the step loop. With the offboard lockstep the endpoint
#: is polled on every step instead (ODOMETRY at 250 Hz; measured: 20 s circle at --speed max
#: 2.40 s wall against 2.15 s at 125 Hz).
ENDPOINT_PERIOD_US = 7500
#: Waiting for the offboard client (``wait_for_client``): the longest sleep between looks at
#: the API link, the wall seconds between its HEARTBEATs there (a client that waits for one
#: hears it as soon as with the clock running at 10x: 1 s of autopilot time), and how often
#: the log says it still waits.
CLIENT_WAIT_POLL_S = 0.05
CLIENT_WAIT_HEARTBEAT_S = 0.1
CLIENT_WAIT_NOTE_S = 10.0


def port_free(port: int, kind: int) -> bool:
    """True if ``port`` (TCP or UDP, by socket type) can be bound on 127.0.0.1 the way the
    vehicle's HIL server binds it (SO_REUSEADDR for TCP: a port whose last connection is in
    TIME_WAIT is free, a port someone listens on is not)."""
    s = socket.socket(socket.AF_INET, kind)
    try:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
    except OSError:
        return False
    finally:
        s.close()
    return True


def free_instance(first: int = 0) -> int | None:
    """The first instance from ``first`` whose HIL (TCP 4560+i) and MAVLink local ports
    (UDP 18570+i, 14580+i) are all free on loopback, or None."""
    for i in range(first, 10):
        if (
            port_free(port_layout.hil_port(i), socket.SOCK_STREAM)
            and port_free(port_layout.gcs_local_port(i), socket.SOCK_DGRAM)
            and port_free(port_layout.api_local_port(i), socket.SOCK_DGRAM)
        ):
            return i
    return None


def _finite3(a: float, b: float, c: float) -> bool:
    return math.isfinite(a) and math.isfinite(b) and math.isfinite(c)


class Autopilot:
    """Owns the parts of one autopilot instance and runs them (see module doc)."""

    def __init__(
        self,
        instance: int = 0,
        estimator: str = "ekf",
        attitude_controller: str = "px4",
        params_dir: Path | None = None,
        airframe: str | None = "iris",
        bind_host: str = "127.0.0.1",
        endpoint: bool = True,
        hil_host: str = "127.0.0.1",
        keep_truth: bool = False,
        pace: float | None = None,
        hil_port: int | None = None,
        signing_key: bytes | None = None,
        offboard_lockstep: bool = False,
        participants: bool = False,
        wait_for_client: bool = False,
    ) -> None:
        """``keep_truth``: also decode HIL_STATE_QUATERNION with the EKF estimator and keep
        it in :attr:`truth` (for tests and benchmarks that compare the estimate with it).
        ``pace``: in lockstep, hold each answer so that simulated time runs at most ``pace``
        times real time (``quadsil up --speed N``); None = answer at once. ``hil_port``: the
        vehicle's TCP port (None: 4560 + instance); tests give each vehicle a port of its own
        (``quadsil vehicle --port 0``) so that no other autopilot can fly it.
        ``offboard_lockstep``: the endpoint waits (bounded) for the offboard client's answer
        to each ODOMETRY (see :mod:`quadsil.autopilot.mavlink.endpoint`), and is polled on
        every step so that the API link can stream ODOMETRY at the 250 Hz of the IMU.
        ``participants``: the endpoint takes lockstep participants on UDP 4560+instance
        (docs/lockstep-participants.md) and is polled on every step too.
        ``wait_for_client``: :meth:`run` connects to the vehicle (whose clock starts with the
        first answer) only once a client was heard on the API link."""
        from quadsil.autopilot.flight.params import ParamStore

        self.instance = instance
        if estimator != "truth":
            # the estimator's declination comes from the World Magnetic Model when GPS first
            # fixes the origin: its import, paid then, would hold the lockstep
            from quadsil.vehicle.sensors.magnetometer import load_field_model

            threading.Thread(target=load_field_model, name="import WMM", daemon=True).start()
        self.params = ParamStore(instance, params_dir)
        self.core = FlightCore(self.params, instance, estimator, attitude_controller, airframe)
        self.hil = HilClient(
            instance, host=hil_host, port=hil_port,
            want_groundtruth=keep_truth or estimator == "truth",
        )
        #: Latest ground truth (HIL_STATE_QUATERNION) as received, when decoded.
        self.truth = None
        self.endpoint = None
        if endpoint:
            from quadsil.autopilot.mavlink.endpoint import MavlinkEndpoint

            self.endpoint = MavlinkEndpoint(self.core, self.params, instance, bind_host=bind_host,
                                            offboard_lockstep=offboard_lockstep,
                                            participants=participants)
        self.offboard_lockstep = offboard_lockstep
        self.participants = participants
        self.wait_for_client = wait_for_client and self.endpoint is not None
        every_step = offboard_lockstep or participants
        self.endpoint_period_us = 0 if every_step else ENDPOINT_PERIOD_US
        if self.endpoint is not None and signing_key is not None:
            # MAVLink 2 signing (quadsil.bridge.mavlink.signing)
            self.endpoint.setup_signing(signing_key)
        self._last_endpoint_usec: int | None = None
        self.pace = WallPace(pace) if pace is not None and pace > 0 else None
        self._stop = threading.Event()
        if self.endpoint is not None:
            self.endpoint.stopped = self._stop.is_set
        self._last_sensor_usec: int | None = None
        self.steps = 0
        self.bad_sensor = 0
        self.bad_gps = 0
        #: Called after every core step with the autopilot (tests pace on simulated time).
        self.on_step: Callable[[Autopilot], None] | None = None
        #: Leave :meth:`after_answer` to the caller (``after_answer_due`` says it is owed).
        self.defer_after_answer = False
        self.after_answer_due = False

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def _say(self, severity: int, text: str) -> None:
        """A STATUSTEXT from the process itself (the simulator link), on every ground link."""
        log.info("STATUSTEXT %d: %s", severity, text)
        if self.endpoint is not None:
            self.endpoint.statustext(severity, text)

    def _poll_endpoint(self) -> None:
        if self.endpoint is not None:
            try:
                self.endpoint.poll(self.core.time_usec)
            except Exception:  # the flight must go on whatever a link does
                log.exception("endpoint poll failed")

    # ------------------------------------------------------------------ messages
    def _on_sensor(self, m) -> None:
        if getattr(m, "id", 0) != 0:
            return  # only instance 0 drives the clock and the controllers
        t = int(m.time_usec)
        core = self.core
        last = self._last_sensor_usec
        if last is not None and t == last:
            self.hil.send_actuators(t, core.motors, core.commander.armed)  # duplicate: same answer
            return
        if last is not None and t < last:
            log.warning("HIL_SENSOR time went back (%d -> %d us): simulator restarted", last, t)
            core.restart()
        self._last_sensor_usec = t
        fu = int(m.fields_updated)
        acc = (float(m.xacc), float(m.yacc), float(m.zacc))
        gyro = (float(m.xgyro), float(m.ygyro), float(m.zgyro))
        if (fu & (ACCEL_BITS | GYRO_BITS)) != (ACCEL_BITS | GYRO_BITS) or not (
            _finite3(*acc) and _finite3(*gyro)
        ):
            self.bad_sensor += 1
            if self.bad_sensor <= 5 or self.bad_sensor % 1000 == 0:
                log.warning(
                    "HIL_SENSOR without valid accel/gyro ignored (%d so far)", self.bad_sensor
                )
            self.hil.send_actuators(t, core.motors, core.commander.armed)
            return
        mag = None
        if fu & MAG_BITS == MAG_BITS:
            mag = (float(m.xmag), float(m.ymag), float(m.zmag))
            if not _finite3(*mag):
                mag = None
        baro = None
        if fu & BARO_BIT:
            p = float(m.abs_pressure)
            baro = p if math.isfinite(p) and 1.0 < p < 1200.0 else None
        temp = float(m.temperature) if fu & TEMPERATURE_BIT else None
        if temp is not None and not math.isfinite(temp):
            temp = None
        motors = core.on_sensor(t, acc, gyro, mag, baro, temp)
        self.steps += 1  # counted before the answer goes out: whoever sees it sees the count
        if self.pace is not None:
            self.pace.hold(t)
        self.hil.send_actuators(t, motors, core.commander.armed)
        if self.defer_after_answer:
            self.after_answer_due = True
        else:
            self.after_answer()

    def after_answer(self) -> None:
        """What follows a step's answer: the endpoint's poll on its schedule, the step hook.
        Run at once, or, with ``defer_after_answer`` (a host of several autopilots), by the
        host once every waiting autopilot has answered its step (``after_answer_due``)."""
        self.after_answer_due = False
        t = self._last_sensor_usec
        le = self._last_endpoint_usec
        if le is None or t < le or t - le >= self.endpoint_period_us:
            self._last_endpoint_usec = t
            self._poll_endpoint()
        if self.on_step is not None:
            self.on_step(self)

    def _on_gps(self, m) -> None:
        lat, lon = m.lat * 1e-7, m.lon * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self.bad_gps += 1
            if self.bad_gps <= 5 or self.bad_gps % 1000 == 0:
                log.warning("HIL_GPS with invalid position ignored (%d so far)", self.bad_gps)
            return
        eph = m.eph * 0.01 if m.eph != 65535 else 99.99
        epv = m.epv * 0.01 if m.epv != 65535 else 99.99
        g = GpsSample(
            time_usec=int(m.time_usec),
            fix_type=int(m.fix_type),
            lat_deg=lat,
            lon_deg=lon,
            alt_m=m.alt * 1e-3,
            eph_m=eph,
            epv_m=epv,
            vel_ned=(m.vn * 0.01, m.ve * 0.01, m.vd * 0.01),
            satellites=int(m.satellites_visible),
        )
        self.core.on_gps(g)

    def _on_truth(self, m) -> None:
        q = tuple(float(v) for v in m.attitude_quaternion)
        if not all(math.isfinite(v) for v in q) or sum(v * v for v in q) < 0.5:
            return
        self.truth = m
        self.core.on_truth(
            q,
            (float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed)),
            m.lat * 1e-7,
            m.lon * 1e-7,
            m.alt * 1e-3,
            (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01),
        )

    def handle(self, m) -> None:
        t = m.mtype
        try:
            if t == "HIL_SENSOR":
                self._on_sensor(m)
            elif t == "HIL_GPS":
                self._on_gps(m)
            elif t == "HIL_STATE_QUATERNION":
                self._on_truth(m)
        except (TypeError, ValueError, AttributeError, OverflowError) as exc:
            log.warning("malformed %s ignored: %s", t, exc)

    # ------------------------------------------------------------------ loop
    def run(self, keep_going: Callable[[], bool] | None = None) -> None:
        """Run until :meth:`stop` (or ``keep_going()`` returns False)."""

        def going() -> bool:
            return not self._stop.is_set() and (keep_going is None or keep_going())

        lost = False
        try:
            if self.wait_for_client and not self._client_heard(going):
                return
            while going():
                if not self.hil.connected and not self.hil.connect(going, self._poll_endpoint):
                    break
                if lost:
                    lost = False
                    self._say(Severity.NOTICE, "Simulator link restored")
                last_poll = time.monotonic()
                while going() and self.hil.connected:
                    msgs = self.hil.poll(0.01)
                    stepped = False
                    for m in msgs:
                        self.handle(m)
                        stepped = stepped or m.mtype == "HIL_SENSOR"
                    now = time.monotonic()
                    if not stepped and now - last_poll > 0.01:
                        self._poll_endpoint()  # clock frozen: still answer the ground links
                        last_poll = now
                    elif stepped:
                        last_poll = now
                if going():
                    log.warning("reconnecting to the simulator")
                    lost = True
                    self._say(Severity.CRITICAL, "Simulator link lost, reconnecting")
        finally:
            self.close()

    def _client_heard(self, going: Callable[[], bool]) -> bool:
        """Serve the ground links (clock not started), with a HEARTBEAT on the API link every
        ``CLIENT_WAIT_HEARTBEAT_S``, until a client is heard there; False if stopped first.
        Says once, then every ``CLIENT_WAIT_NOTE_S``, that it waits."""
        api = self.endpoint.api.link
        start = next_note = next_heartbeat = time.monotonic()
        while going():
            if time.monotonic() >= next_heartbeat:
                self.endpoint.heartbeat_now(self.endpoint.api)
                next_heartbeat += CLIENT_WAIT_HEARTBEAT_S
            self._poll_endpoint()
            if api.partner is not None:
                log.info("offboard client %s:%d heard after %.1f s: connecting to the vehicle",
                         *api.partner, time.monotonic() - start)
                return True
            now = time.monotonic()
            if now >= next_note:
                log.info("waiting for the offboard client on the API link (udp %d) before "
                         "connecting to the vehicle (%.0f s so far)", api.local_port, now - start)
                next_note = now + CLIENT_WAIT_NOTE_S
            api.wait_readable(CLIENT_WAIT_POLL_S)
        return False

    def close(self) -> None:
        self.hil.close()
        if self.endpoint is not None:
            self.endpoint.close()
            self.endpoint = None
