"""MAVLink 2 signing on the autopilot's GCS and API links.

The flight core is the test double ``endpoint_harness.FakeCore``; endpoint, sockets, framing
and pymavlink's signing are the real ones. With a key, both links sign everything they send
and drop every unsigned or wrongly signed frame except RADIO_STATUS / ADSB_VEHICLE /
COLLISION (PX4's MAV_SIGN_CFG=2), count the drops per link and say so once by STATUSTEXT.
"""

from __future__ import annotations

import json
import time

import pytest
from endpoint_harness import Client, FakeCore, Loop, pick_instance
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.flight.params import (
    ParamStore,
    ParamType,
)
from quadsil.autopilot.mavlink.endpoint import (
    MavlinkEndpoint,
    instance_ports,
)
from quadsil.bridge.mavlink.signing import (
    RejectionAnnouncer,
    enable_signing,
    load_signing_key,
    signing_timestamp_now,
)
from quadsil.runtime.errors import UsageError
from quadsil.runtime.signing_options import signing_key_from

M = mavlink2
INSTANCE = pick_instance()
SYSID = INSTANCE + 1
T = (SYSID, 1)
API_LOCAL, API_REMOTE = instance_ports(INSTANCE)["api"]
GCS_LOCAL, _ = instance_ports(INSTANCE)["gcs"]
KEY = bytes(range(1, 33))
WRONG_KEY = bytes(range(101, 133))
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


@pytest.fixture
def env(tmp_path):
    core = FakeCore(system_id=SYSID)
    params = ParamStore(INSTANCE, tmp_path)
    ep = MavlinkEndpoint(core, params, INSTANCE, signing_key=KEY)
    loop = Loop(ep, core, speed=2.0).start()
    clients: list[Client] = []

    def client(key: bytes | None = None, strict: bool = True, **kw) -> Client:
        """A client; with ``key`` it signs, and (``strict``) accepts only signed input."""
        c = Client(**kw)
        clients.append(c)
        if key is not None:
            enable_signing(c.mav, key)
            if strict:
                enable_signing(c.parser, key, sign_outgoing=False, allow_unsigned=None)
        return c

    try:
        yield ep, core, params, client
    finally:
        loop.stop()
        for c in clients:
            c.close()
        ep.close()
        assert not loop.errors, loop.errors


def _xy_p(params: ParamStore) -> float:
    return params.get("MPC_XY_P")


def _wait(cond, timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


# ---------------------------------------------------------------- key file
def test_key_file_raw_hex_and_bad(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex() + "\n")
    assert load_signing_key(raw) == KEY == load_signing_key(hexf)
    for bad in (b"short", b"zz" * 32, KEY + b"!", b""):
        f = tmp_path / "bad.key"
        f.write_bytes(bad)
        with pytest.raises(ValueError, match="32 raw bytes or 64 hex"):
            load_signing_key(f)
    with pytest.raises(UsageError, match="--signing-key: cannot read"):
        signing_key_from(type("A", (), {"signing_key": tmp_path / "missing"})())


def test_rejection_announcer_once_then_periodic_count():
    a = RejectionAnnouncer(interval_usec=10_000_000)
    assert a.update("api", 0, 0) is None
    first = a.update("api", 1, 1_000_000)
    assert first == "api link: rejecting unsigned/badly signed MAVLink"
    assert a.update("api", 7, 2_000_000) is None  # within the interval: quiet
    later = a.update("api", 7, 11_000_001)
    assert later == "api link: 7 unsigned/badly signed rejected"
    assert a.update("api", 7, 40_000_000) is None  # no new rejections: quiet
    assert a.update("gcs", 1, 40_000_000) is not None  # per link


# ---------------------------------------------------------------- endpoint
def test_signed_client_arms_and_sets_param_and_output_is_signed(env):
    ep, core, params, client = env
    c = client(KEY, target=("127.0.0.1", API_LOCAL))
    c.command_long(ARM, 1, target=T)
    ack = c.ack(ARM)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert ("arm", True, False) in core.calls
    c.mav.param_set_send(*T, b"MPC_XY_P", 1.25, ParamType.REAL32)
    echo = c.recv("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P", 2.0)
    assert echo is not None and echo.param_value == pytest.approx(1.25)
    assert _xy_p(params) == pytest.approx(1.25)
    # the strict parser accepts only frames signed with KEY: everything received was signed
    assert c.parser.signing.goodsig_count > 0
    assert c.parser.signing.badsig_count == 0 and c.parser.signing.reject_count == 0
    assert ep.api.link.stats.rx_signature_rejected == 0


def test_unsigned_and_wrong_key_are_ignored_counted_and_announced_once(env):
    ep, core, params, client = env
    observer = client(KEY, bind_port=API_REMOTE)  # the API link's default remote
    assert observer.recv("HEARTBEAT", timeout=3.0) is not None  # signed telemetry arrives
    before = _xy_p(params)
    unsigned = client(None, target=("127.0.0.1", API_LOCAL))
    wrong = client(WRONG_KEY, target=("127.0.0.1", API_LOCAL))
    for c in (unsigned, wrong):
        c.command_long(ARM, 1, target=T)
        c.mav.param_set_send(*T, b"MPC_XY_P", before + 1.0, ParamType.REAL32)
        c.mav.param_request_list_send(*T)  # read-only requests are refused too (PX4 cfg 2)
        c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    gcs_unsigned = client(None, target=("127.0.0.1", GCS_LOCAL))
    gcs_unsigned.command_long(ARM, 1, target=T)
    assert _wait(lambda: ep.api.link.stats.rx_signature_rejected >= 8)
    assert _wait(lambda: ep.gcs.link.stats.rx_signature_rejected >= 1)
    got = observer.drain(1.5)
    types = [m.get_type() for m in got]
    assert "COMMAND_ACK" not in types and "PARAM_VALUE" not in types
    texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
    assert len([t for t in texts if t.startswith("api link: rejecting")]) == 1
    assert len([t for t in texts if t.startswith("gcs link: rejecting")]) == 1
    assert not any(call[0] == "arm" for call in core.calls)
    assert _xy_p(params) == before
    assert ep.api.link.partner is None  # rejected frames do not latch a partner
    assert unsigned.recv("HEARTBEAT", timeout=0.3) is None  # and get no answer
    assert observer.parser.signing.badsig_count == 0


def test_replayed_signed_frame_is_rejected_from_any_port(env):
    ep, core, params, client = env
    c = client(KEY, target=("127.0.0.1", API_LOCAL))
    frame = M.MAVLink_param_set_message(*T, b"MPC_XY_P", 1.25, ParamType.REAL32).pack(c.mav)
    c.send_raw(frame)
    assert c.recv("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P", 2.0) is not None
    c.mav.param_set_send(*T, b"MPC_XY_P", 1.5, ParamType.REAL32)
    assert c.recv("PARAM_VALUE", lambda m: abs(m.param_value - 1.5) < 1e-6, 2.0) is not None
    rejected = ep.api.link.stats.rx_signature_rejected
    c.send_raw(frame)  # the same signed frame again: its timestamp is not newer
    assert _wait(lambda: ep.api.link.stats.rx_signature_rejected == rejected + 1)
    other = client(None, target=("127.0.0.1", API_LOCAL))
    other.send_raw(frame)  # replayed from another port: refused as well
    assert _wait(lambda: ep.api.link.stats.rx_signature_rejected == rejected + 2)
    # a new stream (another link id) whose timestamp is more than 60 s old: refused
    stale = client(KEY, target=("127.0.0.1", API_LOCAL))
    enable_signing(stale.mav, KEY, link_id=7)
    stale.mav.signing.timestamp = signing_timestamp_now() - 120 * 100_000
    stale.mav.param_set_send(*T, b"MPC_XY_P", 2.0, ParamType.REAL32)
    assert _wait(lambda: ep.api.link.stats.rx_signature_rejected == rejected + 3)
    assert c.recv("PARAM_VALUE", lambda m: abs(m.param_value - 1.5) > 1e-6, 0.5) is None
    assert params.get("MPC_XY_P") == pytest.approx(1.5)


def test_wrong_key_frame_with_future_timestamp_does_not_lock_out_the_right_key(env):
    """pymavlink records a stream's timestamp before it checks the hash; the link undoes
    that for a datagram whose frames were all refused, so a forged frame cannot push the
    stream's timestamp ahead and get the real sender's frames refused as replays."""
    ep, core, params, client = env
    forger = client(WRONG_KEY, target=("127.0.0.1", API_LOCAL))
    forger.mav.signing.timestamp = signing_timestamp_now() + 3600 * 100_000
    forger.mav.param_set_send(*T, b"MPC_XY_P", 2.0, ParamType.REAL32)
    assert _wait(lambda: ep.api.link.stats.rx_signature_rejected >= 1)
    c = client(KEY, target=("127.0.0.1", API_LOCAL))
    c.mav.param_set_send(*T, b"MPC_XY_P", 1.75, ParamType.REAL32)
    assert c.recv("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P", 2.0) is not None
    assert params.get("MPC_XY_P") == pytest.approx(1.75)


def test_no_key_unchanged_unsigned_works(tmp_path):
    core = FakeCore(system_id=SYSID)
    ep = MavlinkEndpoint(core, ParamStore(INSTANCE, tmp_path), INSTANCE)
    loop = Loop(ep, core, speed=2.0).start()
    c = Client(target=("127.0.0.1", API_LOCAL))
    try:
        c.command_long(ARM, 1, target=T)
        ack = c.ack(ARM)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert c.parser.signing.sig_count == 0  # output not signed without a key
    finally:
        loop.stop()
        c.close()
        ep.close()
    assert not loop.errors and not ep.signing



# ---------------------------------------------------------------- end to end
@pytest.mark.e2e
def test_up_with_signing_key_real_autopilot(tmp_path):
    """``quadsil up --signing-key``: the real autopilot process signs its telemetry, obeys a
    client with the key and ignores (and announces) one without it."""
    from up_harness import running_up

    keyfile = tmp_path / "mavlink.key"
    keyfile.write_text(KEY.hex() + "\n")
    with running_up(tmp_path, speed=2.0, extra=("--signing-key", str(keyfile), "--no-zenoh")) as (
        first, _proc, _children,
    ):
        sysid = first + 1
        api_local, api_remote = instance_ports(first)["api"]
        clients = []
        try:
            observer = Client(bind_port=api_remote)
            good = Client(target=("127.0.0.1", api_local))
            bad = Client(target=("127.0.0.1", api_local))
            clients += [observer, good, bad]
            for c in (observer, good):
                enable_signing(c.mav, KEY)
                enable_signing(c.parser, KEY, sign_outgoing=False, allow_unsigned=None)
            assert observer.recv("HEARTBEAT", timeout=20.0) is not None  # signed, verified
            good.mav.param_set_send(sysid, 1, b"MPC_XY_P", 1.3, ParamType.REAL32)
            echo = good.recv("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P", 10.0)
            assert echo is not None and echo.param_value == pytest.approx(1.3)
            bad.mav.param_set_send(sysid, 1, b"MPC_XY_P", 2.6, ParamType.REAL32)
            bad.command_long(ARM, 1, target=(sysid, 1))
            st = observer.recv(
                "STATUSTEXT", lambda m: m.text.startswith("api link: rejecting"), 10.0
            )
            assert st is not None
            assert observer.recv("COMMAND_ACK", lambda m: m.command == ARM, 1.0) is None
            good.mav.param_request_read_send(sysid, 1, b"MPC_XY_P", -1)
            now = good.recv("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P", 10.0)
            assert now is not None and now.param_value == pytest.approx(1.3)
            assert good.parser.signing.badsig_count == 0
        finally:
            for c in clients:
                c.close()


@pytest.mark.e2e
def test_signed_fly_completes_every_frame_signed(tmp_path):
    """``quadsil fly --signing-key``: autopilot and offboard node sign everything; the flight
    completes; every frame of the node's .tlog (both directions) verifies with the key."""
    from pymavlink import mavutil
    from test_fly import _finish, _free_instance, _start_fly, _wait_ports_released

    keyfile = tmp_path / "mavlink.key"
    keyfile.write_bytes(KEY)  # raw form
    i = _free_instance()
    proc = _start_fly(tmp_path, i, "circle", "--duration", "2", "--speed", "max",
                      "--signing-key", str(keyfile))  # fmt: skip
    out, err = _finish(proc, 180)
    assert proc.returncode == 0, f"{out}\n{err}"
    _wait_ports_released(i)
    assert json.loads((tmp_path / "fly.json").read_text())["status"] == "completed"
    path = str(tmp_path / "run" / "link.tlog")

    def count(key: bytes | None) -> tuple[dict[str, int], int]:
        """Messages of the tlog by type (verified with ``key`` if given: frames failing it are
        BAD_DATA) and how many of them carried a valid signature."""
        tlog = mavutil.mavlink_connection(path, dialect="common")
        if key is not None:
            # initial_timestamp 0: pymavlink otherwise starts its replay clock at "now" and
            # refuses frames signed more than 60 s before the log is read (a slow run's first
            # minute), which would be a replay check, not a signature check.
            tlog.setup_signing(key, sign_outgoing=False, initial_timestamp=0)
        got: dict[str, int] = {}
        good = 0
        try:
            while (m := tlog.recv_match()) is not None:
                got[m.get_type()] = got.get(m.get_type(), 0) + 1
                good += bool(m.get_signed())
        finally:
            tlog.close()
        return got, good

    everything, _ = count(None)
    signed, verified = count(KEY)
    assert signed == everything and verified == sum(everything.values())
    assert set(count(WRONG_KEY)[0]) == {"BAD_DATA"}  # nothing verifies with another key
    assert signed.get("ODOMETRY", 0) > 400 and signed.get("SET_ATTITUDE_TARGET", 0) > 400
    assert signed.get("COMMAND_LONG", 0) >= 3 and signed.get("COMMAND_ACK", 0) >= 3
