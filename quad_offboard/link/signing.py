"""MAVLink 2 message signing (the MAVLink signing specification), for ``fly`` and the SITL alike.

The cryptography and framing are pymavlink's (``MAVLink.signing``: SHA-256 over the secret key and
the frame, a 48-bit signature, a 48-bit timestamp in 10 us units since 2015-01-01, a link id). This
module adds what a deployment needs around it:

* the key comes from a file only (never a command-line value, never logged): 64 hex digits, or 32
  raw bytes; a key file readable by group or others is refused, as ssh refuses such a private key;
* one signing state per link, shared by every parser of that link, so that a replay from another
  sender address meets the same per-stream timestamps;
* the signature is checked *before* the stream's timestamp is advanced. pymavlink records the
  timestamp of a frame before it compares the signature, so one forged frame with a timestamp in the
  future would make every later genuine frame of that stream "old" (a denial of service);
* every rejection is counted with its reason (unsigned, wrong signature, replayed / old timestamp,
  a new stream more than a minute behind), so that the SITL can say why and ``fly`` can explain a
  silent autopilot.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import stat
import time
import types
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from quad_offboard.config import ConfigError

#: the signing epoch (2015-01-01T00:00:00Z) in Unix seconds
EPOCH_2015 = 1420070400
#: messages a receiver may accept unsigned even when signing is required (the spec names RADIO_STATUS,
#: which a radio modem injects without the key)
UNSIGNED_ALLOWED = frozenset({109})  # RADIO_STATUS
#: a new stream is accepted if its timestamp is at most this far (10 us units) behind ours: 1 minute
NEW_STREAM_WINDOW = 6000 * 1000


class SigningError(ConfigError):
    """A signing key file that cannot be used; the message says how to fix it (a configuration error:
    the commands report it and exit 2)."""


def load_key(path: str | Path) -> bytes:
    """The 32-byte secret key in *path*: 64 hex digits (whitespace ignored) or 32 raw bytes."""
    p = Path(path).expanduser()
    try:
        st = p.stat()
        data = p.read_bytes()
    except OSError as exc:
        raise SigningError(f"signing key {p}: cannot read it ({exc.strerror or exc}); create one with "
                           "`quad-offboard keygen FILE`") from exc
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SigningError(f"signing key {p}: readable by group or others (mode {stat.S_IMODE(st.st_mode):o}); "
                           f"chmod 600 {p}")
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise SigningError(f"signing key {p}: expected 64 hex digits or 32 raw bytes, got {len(data)} bytes; "
                       "create one with `quad-offboard keygen FILE`")


def generate_key(path: str | Path) -> Path:
    """Write a new random key to *path* (64 hex digits, mode 600); never overwrites a file."""
    p = Path(path).expanduser()
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32) + "\n")
    return p


def key_id(key: bytes) -> str:
    """A short fingerprint of *key* to show in logs in place of the key (first 8 hex of its SHA-256)."""
    return hashlib.sha256(key).hexdigest()[:8]


def now_timestamp() -> int:
    """The signing timestamp now: 10 us units since 2015-01-01."""
    return int((time.time() - EPOCH_2015) * 1e5)


@dataclass
class SigningState:
    """What one link's signing did: rejections by reason and by message id."""

    require: bool
    rejected: Counter = field(default_factory=Counter)       # reason -> count
    rejected_ids: Counter = field(default_factory=Counter)   # (reason, msg id) -> count
    accepted_unsigned: int = 0
    last_reason: str | None = None


def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """pymavlink's check, reordered: the signature first, the stream's timestamp only for a genuine
    frame (see the module docstring)."""
    sig = self.signing
    h = hashlib.new("sha256")
    h.update(sig.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != msgbuf[-6:]:
        self._qo_reason = "wrong signature"
        return False
    tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
    timestamp = tlow + (thigh << 32)
    stream = (msgbuf[-13], src_system, src_component)
    last = sig.stream_timestamps.get(stream)
    if last is not None and timestamp <= last:
        self._qo_reason = "replayed (timestamp not newer than the stream's last)"
        return False
    if last is None and timestamp + NEW_STREAM_WINDOW < sig.timestamp:
        self._qo_reason = "stale (a new stream more than a minute behind)"
        return False
    sig.stream_timestamps[stream] = timestamp
    sig.timestamp = max(sig.timestamp, timestamp)
    self._qo_reason = None
    return True


def enable(mav, key: bytes, state: SigningState, link_id: int = 0) -> None:
    """Sign everything *mav* sends and check what it receives with *key*. Unsigned frames are accepted
    only if signing is not required (or the message is in :data:`UNSIGNED_ALLOWED`)."""
    mav.signing.secret_key = key
    mav.signing.link_id = int(link_id) & 0xFF
    mav.signing.timestamp = now_timestamp()
    mav.signing.sign_outgoing = True

    def allow_unsigned(parser, msg_id: int) -> bool:
        reason = getattr(parser, "_qo_reason", None) or "unsigned"
        parser._qo_reason = None
        if not state.require or (reason == "unsigned" and msg_id in UNSIGNED_ALLOWED):
            state.accepted_unsigned += 1
            return True
        state.rejected[reason] += 1
        state.rejected_ids[(reason, msg_id)] += 1
        state.last_reason = reason
        return False

    mav.signing.allow_unsigned_callback = allow_unsigned
    _check_first(mav)


def share(parser, source) -> None:
    """*parser* checks with *source*'s signing state (one per link: a frame replayed from another
    sender address meets the same stream timestamps)."""
    parser.signing = source.signing
    _check_first(parser)


def _check_first(mav) -> None:
    mav._qo_reason = None
    mav.check_signature = types.MethodType(_check_signature, mav)
