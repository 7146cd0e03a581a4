"""One MAVLink 2 UDP link of the embedded autopilot, addressed like PX4 SITL's.

As PX4 (``mavlink_main.cpp`` ``init_udp``, ``mavlink_receiver.cpp``) a link binds a local port
(GCS 18570+i, API 14580+i) and sends to ``127.0.0.1:<remote>`` (GCS 14550, API 14540+i); the
first source with a valid frame is latched as the partner for good. Beyond PX4, for several
clients: every further source with a valid frame receives the link's output until silent for
``client_timeout_usec`` of autopilot time (at most ``max_clients``), and the default remote keeps
receiving it after a partner latched. A source other than the partner may deliver at most
``source_rate_limit`` datagrams per wall second; the rest is dropped unread (``rx_flood_dropped``).
Only loopback sources are accepted; each source has its own ``robust_parsing`` parser, so bad
bytes are counted and logged (rate-limited), never raised out of :meth:`UdpLink.poll`.
Outgoing frames are MAVLink 2 from one ``MAVLink`` object per link (its sequence); signing via
:meth:`UdpLink.setup_signing`. Between :meth:`UdpLink.begin_batch` and :meth:`UdpLink.flush` the
frames go out as few datagrams as fit in :data:`MAX_BATCH_BYTES`, in order, as PX4 sends one
turn of its loop; :func:`frame_v2` packs unsigned frames byte-identical to pymavlink's.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.mavlink.set_attitude_target import decode_attitude_target

# the framing the vehicle's HIL link uses too (one implementation)
from quadsil.bridge.mavlink.mavlink_v2 import (
    frame_payload_v2,
    lone_frame_payload,
)

log = logging.getLogger(__name__)

Address = tuple[str, int]

#: Seconds of wall-clock time between two log lines about malformed input on one link.
_LOG_INTERVAL_S = 5.0
#: Datagrams per wall second accepted from one source other than the partner (module doc).
SOURCE_RATE_LIMIT = 2000
#: Largest datagram a batch fills (module doc): an Ethernet MTU's UDP payload (1500 - 28), so
#: that a link bound beyond loopback never needs IP fragments; five frames of the largest
#: MAVLink 2 size (280 bytes) fit.
MAX_BATCH_BYTES = 1472


@dataclass
class LinkStats:
    """Counters of one link (all monotonic)."""

    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_messages: int = 0
    rx_bad: int = 0  # bad CRC / malformed frames (MAVLink_bad_data or parser exceptions)
    rx_unknown: int = 0  # valid framing, message id not in the dialect
    rx_rejected_sources: int = 0
    rx_signature_rejected: int = 0  # unsigned / wrongly signed / replayed (signing on)
    rx_flood_dropped: int = 0  # over a non-partner source's rate limit, dropped unread
    tx_messages: int = 0
    tx_errors: int = 0


class _Fanout:
    """File-like sink for pymavlink's ``MAVLink.send``: the frame to every destination (one
    datagram, or into the open batch)."""

    def __init__(self, link: UdpLink) -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link._emit(bytes(buf))


def _is_loopback(host: str) -> bool:
    return host.startswith("127.")




def _capture_payload(mav, crc_extra, payload, force_mavlink1=False):  # noqa: ARG001
    return payload


def payload_of(msg: mavlink2.MAVLink_message) -> bytes:
    """The packed payload of ``msg``, laid out by pymavlink's generated ``pack``."""
    msg._pack = _capture_payload  # type: ignore[method-assign]  # shadow, then restore
    try:
        return msg.pack(None)
    finally:
        del msg._pack


def frame_v2(mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message) -> bytes:
    """An unsigned MAVLink 2 frame of ``msg``, byte-identical to ``mav.send``'s (empty-byte
    truncation, mav's ids and sequence number, CRC with crc_extra); bumps ``mav.seq``.

    About five times cheaper than pymavlink's ``pack``, which matters for the telemetry
    streams in lockstep faster than real time (tests compare both).
    """
    # not msg.id: HIGHRES_IMU, STATUSTEXT... have an "id" field
    return frame_payload_v2(mav, msg.get_msgId(), msg.crc_extra, payload_of(msg))


def _decode_plan(cls: type) -> tuple:
    """(class, crc_extra, unpacker, [(start, length) of each field in constructor order])
    of a pymavlink message class: how ``MAVLink.decode`` maps the unpacked wire tuple back."""
    lengths = cls.lengths
    plan = [(sum(lengths[:order]), lengths[order]) for order in cls.orders]
    return cls, cls.crc_extra, cls.unpacker, plan


#: Messages :func:`decode_v2` decodes: SET_POSITION_TARGET_LOCAL_NED, an offboard setpoint up
#: to 250 Hz in lockstep faster than real time (pymavlink's byte-wise parse of one costs ~15
#: us, this ~3 us). SET_ATTITUDE_TARGET has a leaner record of its own (set_attitude_target.py).
_FAST_DECODE = {
    cls.id: _decode_plan(cls) for cls in (mavlink2.MAVLink_set_position_target_local_ned_message,)
}


def decode_v2(parser: mavlink2.MAVLink, data: bytes) -> mavlink2.MAVLink_message | None:
    """``data`` as the pymavlink message ``parser.parse_buffer`` would return for it, when
    ``data`` is exactly one unsigned MAVLink 2 frame of a message in :data:`_FAST_DECODE` with
    a good CRC and ``parser`` checks no signatures; else None (then pymavlink parses it).

    Built as pymavlink's ``MAVLink.decode`` builds it (zero-padded payload, fields in
    constructor order, arrays as lists, ``_msgbuf``, ``_payload``, ``_crc``, ``_header``) and
    counted on ``parser`` as ``parse_char`` counts it; tests compare both.
    """
    n = len(data)
    if n < 12 or parser.signing.secret_key is not None:
        return None
    msgid = data[7] | (data[8] << 8) | (data[9] << 16)
    plan = _FAST_DECODE.get(msgid)
    if plan is None:
        return None
    cls, crc_extra, unpacker, fields = plan
    payload = lone_frame_payload(data, msgid, crc_extra, unpacker.size)
    if payload is None:
        return None
    crc = data[n - 2] | (data[n - 1] << 8)
    t = unpacker.unpack_from(payload)
    args = []
    for tip, length in fields:
        v = t[tip]
        if length != 1 and not isinstance(v, bytes):
            v = list(t[tip : tip + length])
        elif isinstance(v, bytes):
            v = v.rstrip(b"\x00")
        args.append(v)
    m = cls(*args)
    msgbuf = bytearray(data)
    m._signed = False
    m._msgbuf = msgbuf
    m._payload = msgbuf[6 : n - 2]
    m._crc = crc
    m._header = mavlink2.MAVLink_header(msgid, 0, data[3], data[1], data[4], data[5], data[6])
    parser.total_bytes_received += n
    parser.total_packets_received += 1
    return m


class UdpLink:
    """A PX4-style UDP MAVLink link bound to ``host:local_port``."""

    def __init__(
        self,
        name: str,
        local_port: int,
        remote_port: int,
        system_id: int,
        component_id: int = 1,
        host: str = "127.0.0.1",
        client_timeout_usec: int = 10_000_000,
        max_clients: int = 16,
        max_datagrams_per_poll: int = 512,
        source_rate_limit: int = SOURCE_RATE_LIMIT,
    ) -> None:
        self.name = name
        self.source_rate_limit = source_rate_limit
        self._rate: dict[Address, list] = {}  # source -> [window start (wall s), datagrams]
        self.host = host
        self.local_port = local_port
        self.default_remote: Address = (host, remote_port)
        self.partner: Address | None = None
        self.client_timeout_usec = client_timeout_usec
        self.max_clients = max_clients
        self.max_datagrams_per_poll = max_datagrams_per_poll
        self.stats = LinkStats()
        self._extras: dict[Address, int] = {}  # address -> last heard (autopilot usec)
        self._parsers: dict[Address, mavlink2.MAVLink] = {}
        self._last_log = -1e9
        self._suppressed = 0
        self._signing_key: bytes | None = None
        self._allow_unsigned: Callable[[mavlink2.MAVLink, int], bool] | None = None
        #: last accepted signing timestamp per (link_id, sysid, compid), shared by the
        #: parsers of all sources so that a frame replayed from another port is refused too
        self._stream_timestamps: dict[tuple[int, int, int], int] = {}
        self._now_usec = 0

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind((host, local_port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        # poll(0) says "nothing to read" without the exception of a recvfrom that would block
        self._readable = select.poll()
        self._readable.register(self.sock, select.POLLIN)
        self.mav = self._new_mav(system_id, component_id)
        self.mav.file = _Fanout(self)
        self._destinations: list[Address] = [self.default_remote]
        #: frames of the open batch (None: no batch, every frame is sent at once)
        self._batch: list[bytes] | None = None
        self._batch_len = 0

    # ------------------------------------------------------------------ setup
    def _new_mav(self, system_id: int = 0, component_id: int = 0) -> mavlink2.MAVLink:
        mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        mav.robust_parsing = True
        if self._signing_key is not None:
            mav.signing.secret_key = self._signing_key
            mav.signing.sign_outgoing = True
            mav.signing.allow_unsigned_callback = self._allow_unsigned
            mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            mav.signing.stream_timestamps = self._stream_timestamps
        return mav

    def setup_signing(
        self,
        key: bytes,
        allow_unsigned: Callable[[mavlink2.MAVLink, int], bool] | None = None,
        link_id: int = 0,
    ) -> None:
        """Sign outgoing frames with ``key`` (32 bytes) and check incoming signatures.

        ``allow_unsigned(mav, msg_id) -> bool`` decides about unsigned frames (None: reject).
        Not used by default (signing stays off on SITL loopback links, as in PX4 SITL).
        """
        if len(key) != 32:
            raise ValueError("MAVLink 2 signing key must be 32 bytes")
        self._signing_key = bytes(key)
        self._allow_unsigned = allow_unsigned
        for mav in [self.mav, *self._parsers.values()]:
            mav.signing.secret_key = self._signing_key
            mav.signing.allow_unsigned_callback = allow_unsigned
            mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            mav.signing.stream_timestamps = self._stream_timestamps
        self.mav.signing.sign_outgoing = True
        self.mav.signing.link_id = link_id

    # ------------------------------------------------------------------ addressing
    def destinations(self) -> list[Address]:
        """Where the link sends: default remote, partner, additional clients (no duplicates)."""
        return list(self._destinations)

    def clients(self) -> list[Address]:
        """Sources heard from: the partner first, then additional clients."""
        out = [self.partner] if self.partner is not None else []
        return out + list(self._extras)

    def _rebuild_destinations(self) -> None:
        dests = [self.default_remote]
        for addr in self.clients():
            if addr not in dests:
                dests.append(addr)
        self._destinations = dests

    def _note_source(self, addr: Address, now_usec: int) -> None:
        if self.partner is None:
            self.partner = addr
            log.info("%s link: partner %s:%d latched", self.name, *addr)
            self._rebuild_destinations()
            return
        if addr == self.partner:
            return
        if addr not in self._extras:
            if len(self._extras) >= self.max_clients:
                oldest = min(self._extras, key=self._extras.__getitem__)
                del self._extras[oldest]
                self._parsers.pop(oldest, None)
            log.info("%s link: additional client %s:%d", self.name, *addr)
            self._extras[addr] = now_usec
            self._rebuild_destinations()
        else:
            self._extras[addr] = now_usec

    def _expire(self, now_usec: int) -> None:
        stale = [a for a, t in self._extras.items() if now_usec - t > self.client_timeout_usec]
        if not stale:
            return
        for addr in stale:
            log.info("%s link: client %s:%d silent, dropped", self.name, *addr)
            del self._extras[addr]
            self._parsers.pop(addr, None)
        self._rebuild_destinations()

    # ------------------------------------------------------------------ sending
    def send(self, msg: mavlink2.MAVLink_message) -> None:
        """Pack ``msg`` with this link's sequence number and send it to every destination."""
        try:
            if self._signing_key is None:
                frame = frame_v2(self.mav, msg)
            else:
                self.mav.send(msg)  # pymavlink signs; its file is _Fanout -> _emit
                self.stats.tx_messages += 1
                return
        except Exception as exc:  # a packing error must not stop the autopilot
            self.stats.tx_errors += 1
            self._complain(f"cannot pack {msg.get_type()}: {exc}")
            return
        self._emit(frame)
        self.stats.tx_messages += 1

    @property
    def signed(self) -> bool:
        """True once :meth:`setup_signing` was called (frames are then pymavlink's)."""
        return self._signing_key is not None

    def send_payload(self, msg_id: int, crc_extra: int, payload: bytes) -> None:
        """Send a message packed elsewhere (``payload``: its whole wire layout) as
        :meth:`send` sends the message; unsigned links only (signing needs pymavlink's
        message: use :meth:`send`)."""
        if self._signing_key is not None:
            raise RuntimeError("send_payload on a signed link")
        self._emit(frame_payload_v2(self.mav, msg_id, crc_extra, payload))
        self.stats.tx_messages += 1

    def begin_batch(self) -> None:
        """From now until :meth:`flush`, gather the frames sent into few datagrams (module
        doc). A batch already open stays open."""
        if self._batch is None:
            self._batch = []
            self._batch_len = 0

    def flush(self) -> None:
        """Send the open batch's frames (one datagram per :data:`MAX_BATCH_BYTES`) and close
        the batch; nothing happens without one."""
        batch = self._batch
        self._batch = None
        if batch:
            self._send_frames(batch)

    def _send_frames(self, frames: list[bytes]) -> None:
        """Whole frames, in order, as one datagram."""
        self._send_datagram(frames[0] if len(frames) == 1 else b"".join(frames))

    def _emit(self, frame: bytes) -> None:
        """One packed frame: into the open batch (sending the batch first if the frame would
        overfill its datagram), else at once as a datagram of its own."""
        batch = self._batch
        if batch is None:
            self._send_datagram(frame)
            return
        if batch and self._batch_len + len(frame) > MAX_BATCH_BYTES:
            self._send_frames(batch)
            batch.clear()
            self._batch_len = 0
        batch.append(frame)
        self._batch_len += len(frame)

    def _send_datagram(self, buf: bytes) -> None:
        for addr in self._destinations:
            try:
                self.sock.sendto(buf, addr)
            except OSError as exc:
                # ECONNREFUSED can surface from an earlier ICMP; a full buffer drops the frame.
                self.stats.tx_errors += 1
                if exc.errno not in (errno.ECONNREFUSED, errno.EAGAIN, errno.ENOBUFS):
                    self._complain(f"sendto {addr}: {exc}")

    # ------------------------------------------------------------------ receiving
    def poll(self, now_usec: int) -> list[tuple[mavlink2.MAVLink_message, Address]]:
        """All valid messages received since the last call, with their source address."""
        self._now_usec = now_usec
        out: list[tuple[mavlink2.MAVLink_message, Address]] = []
        readable = self._readable.poll
        for _ in range(self.max_datagrams_per_poll):
            if not readable(0):
                break
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ECONNREFUSED reported for an earlier send
                if exc.errno != errno.ECONNREFUSED:
                    self._complain(f"recvfrom: {exc}")
                continue
            self.stats.rx_datagrams += 1
            self.stats.rx_bytes += len(data)
            addr = (addr[0], addr[1])
            if not _is_loopback(addr[0]):
                self.stats.rx_rejected_sources += 1
                self._complain(f"datagram from non-loopback {addr[0]} ignored")
                continue
            if addr != self.partner and self._flooding(addr):
                self.stats.rx_flood_dropped += 1
                continue
            good = self._parse(data, addr, out)
            if good:
                self._note_source(addr, now_usec)
        self._expire(now_usec)
        return out

    def _flooding(self, addr: Address) -> bool:
        """True if ``addr`` is over its datagrams of this wall second (module doc)."""
        now = time.monotonic()
        window = self._rate.get(addr)
        if window is None or now - window[0] >= 1.0:
            if len(self._rate) >= 4 * self.max_clients:
                self._rate.clear()
            self._rate[addr] = [now, 1]
            return False
        window[1] += 1
        if window[1] <= self.source_rate_limit:
            return False
        if window[1] == self.source_rate_limit + 1:
            self._complain(f"more than {self.source_rate_limit} datagrams/s from "
                           f"{addr[0]}:{addr[1]}: the rest of this second dropped unread")
        return True

    def wait_readable(self, timeout_s: float) -> bool:
        """Block until a datagram can be read or ``timeout_s`` (wall clock) has passed; False
        if the socket is closed (the offboard lockstep's bounded wait uses this)."""
        try:
            select.select([self.sock], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return False
        return True

    def _parse(
        self, data: bytes, addr: Address, out: list[tuple[mavlink2.MAVLink_message, Address]]
    ) -> bool:
        parser = self._parsers.get(addr)
        if parser is None:
            if len(self._parsers) >= 4 * self.max_clients:
                # forget parsers of sources that never became clients
                keep = set(self.clients())
                for a in [a for a in self._parsers if a not in keep]:
                    del self._parsers[a]
            parser = self._new_mav()
            self._parsers[addr] = parser
        m = None
        if self._signing_key is None:
            m = decode_attitude_target(parser, data) or decode_v2(parser, data)
        if m is not None:  # an unsigned offboard setpoint alone in its datagram: fast
            self.stats.rx_messages += 1
            out.append((m, addr))
            return True
        # A UDP datagram carries whole frames (PX4, MAVSDK, QGC and MAVProxy never split one
        # across datagrams), so each datagram is parsed from a clean state: a truncated or
        # garbage datagram cannot swallow the valid frame that follows it.
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
        parser.have_prefix_error = False
        good = False
        stamps = self._stream_timestamps
        stamps_before = dict(stamps) if self._signing_key is not None else None
        refused = 0
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises MAVError and others on odd input
            self.stats.rx_bad += 1
            self._complain(f"unparseable datagram from {addr[0]}:{addr[1]}: {exc}")
            self._parsers[addr] = self._new_mav()  # drop partial state
            return False
        for m in msgs:
            if isinstance(m, mavlink2.MAVLink_bad_data):
                if m.reason == "Invalid signature":  # pymavlink's reason (signing on)
                    self.stats.rx_signature_rejected += 1
                    refused += 1
                    self._complain(f"unsigned or badly signed frame from {addr[0]}:{addr[1]}")
                    continue
                self.stats.rx_bad += 1
                self._complain(f"bad frame from {addr[0]}:{addr[1]}: {m.reason}")
                continue
            if isinstance(m, mavlink2.MAVLink_unknown):
                self.stats.rx_unknown += 1
                self._complain(f"unknown message id {m.get_msgId()} from {addr[0]}:{addr[1]}")
                good = True
                continue
            self.stats.rx_messages += 1
            good = True
            out.append((m, addr))
        if refused and not good and stamps_before is not None and stamps != stamps_before:
            # pymavlink stores a stream's timestamp before it checks the hash: a forged frame
            # must not move it ahead (the real sender's frames would then look replayed)
            stamps.clear()
            stamps.update(stamps_before)
        if parser.buf_len() > 0:  # the datagram ended inside a frame
            self.stats.rx_bad += 1
            self._complain(f"truncated frame from {addr[0]}:{addr[1]}")
        return good

    def _complain(self, text: str) -> None:
        now = time.monotonic()
        if now - self._last_log >= _LOG_INTERVAL_S:
            extra = f" ({self._suppressed} similar suppressed)" if self._suppressed else ""
            log.warning("%s link: %s%s", self.name, text, extra)
            self._last_log = now
            self._suppressed = 0
        else:
            self._suppressed += 1

    def close(self) -> None:
        """Send what a batch holds, then close the socket (idempotent)."""
        with contextlib.suppress(OSError):
            self.flush()
        with contextlib.suppress(OSError, KeyError, ValueError):
            self._readable.unregister(self.sock)
        with contextlib.suppress(OSError):
            self.sock.close()
