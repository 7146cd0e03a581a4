"""MAVLink 2 signing keys and PX4's unsigned-message policy.

Key file (``--signing-key FILE`` of ``quadsil autopilot``, ``up``, ``fly`` and the offboard
node): either exactly 32 raw bytes, or 64 hexadecimal characters (surrounding whitespace and a
trailing newline allowed), e.g. made with ``python -c "import os; print(os.urandom(32).hex())"
> key.hex``. Every party of a signed flight reads the same file.

Policy with a key set: PX4's ``MAV_SIGN_CFG = 2`` ("always require"), i.e. every unsigned or
wrongly signed frame is dropped, read-only requests and heartbeats included, except
RADIO_STATUS, ADSB_VEHICLE and COLLISION, which PX4 always accepts unsigned (PX4's signing
control in src/modules/mavlink). Signatures, timestamps (10 us units since 2015-01-01) and
replay protection are pymavlink's (``MAVLink.check_signature``: per stream ``(link_id, sysid,
compid)`` a timestamp not newer than the last accepted one is rejected; a new stream is accepted
if its timestamp is at most 60 s behind the receiver's own).
"""

from __future__ import annotations

import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

KEY_LEN = 32

#: Message ids PX4 accepts unsigned even when signing is required.
ALWAYS_ACCEPTED_UNSIGNED = frozenset(
    {
        mavlink2.MAVLINK_MSG_ID_RADIO_STATUS,
        mavlink2.MAVLINK_MSG_ID_ADSB_VEHICLE,
        mavlink2.MAVLINK_MSG_ID_COLLISION,
    }
)

#: Unix time of the MAVLink signing epoch (2015-01-01 00:00 UTC).
SIGNING_EPOCH_UNIX_S = 1420070400


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte secret in ``path`` (32 raw bytes or 64 hex characters).

    Raises ValueError with a one-line message for a missing, unreadable or malformed file.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read signing key file {p}: {exc.strerror or exc}") from exc
    if len(data) == KEY_LEN:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            raise ValueError(
                f"signing key file {p} holds 64 characters that are not all hexadecimal "
                "(0-9, a-f); it must hold 32 raw bytes or 64 hex characters"
            ) from None
    raise ValueError(
        f"signing key file {p} must hold 32 raw bytes or 64 hex characters "
        f"(it has {len(data)} bytes)"
    )


def px4_allow_unsigned(_mav: mavlink2.MAVLink, msg_id: int) -> bool:
    """pymavlink ``allow_unsigned_callback`` for PX4's MAV_SIGN_CFG = 2."""
    return msg_id in ALWAYS_ACCEPTED_UNSIGNED


def signing_timestamp_now() -> int:
    """The current MAVLink signing timestamp (10 us units since 2015-01-01)."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)


class RejectionAnnouncer:
    """Rate-limited STATUSTEXT texts about a link's signature rejections.

    The first rejection on a link is announced at once; after that, at most one text per
    ``interval_usec`` of autopilot time, and only when the count has grown.
    """

    def __init__(self, interval_usec: int = 10_000_000) -> None:
        self.interval_usec = int(interval_usec)
        self._announced: dict[str, tuple[int, int]] = {}  # link -> (count, usec) announced

    def update(self, link: str, count: int, now_usec: int) -> str | None:
        """The text to send now for ``link`` with ``count`` rejections so far, or None."""
        last = self._announced.get(link)
        if count <= 0 or (last is not None and count <= last[0]):
            return None
        if last is None:
            self._announced[link] = (count, now_usec)
            return f"{link} link: rejecting unsigned/badly signed MAVLink"  # <= 50 chars
        if now_usec - last[1] < self.interval_usec and now_usec >= last[1]:
            return None
        self._announced[link] = (count, now_usec)
        return f"{link} link: {count} unsigned/badly signed rejected"


def enable_signing(
    mav: mavlink2.MAVLink,
    key: bytes,
    sign_outgoing: bool = True,
    link_id: int = 0,
    allow_unsigned=px4_allow_unsigned,
) -> None:
    """Configure a bare pymavlink ``MAVLink`` object as ``mavfile.setup_signing`` would: sign
    what it packs (``sign_outgoing``) and, when parsing, accept only frames signed with
    ``key`` (plus what ``allow_unsigned(mav, msg_id)`` lets through)."""
    if len(key) != KEY_LEN:
        raise ValueError("MAVLink 2 signing key must be 32 bytes")
    mav.signing.secret_key = bytes(key)
    mav.signing.sign_outgoing = sign_outgoing
    mav.signing.link_id = int(link_id)
    mav.signing.timestamp = signing_timestamp_now()
    mav.signing.allow_unsigned_callback = allow_unsigned
