"""MAVLink 2 message signing, shared by the companion, the mock vehicle and the rUAV emulator.

The key is never a command-line value and never logged. It comes from ``--signing-key-file F``
or, failing that, the environment variable ``TUAV_SIGNING_KEY``. The 32-byte secret is
``sha256(bytes.strip())`` of the file's or variable's content, so any passphrase or key file
works and every process derives the same secret from the same text.

With a key, a connection signs everything it sends and drops (pymavlink: a ``BAD_DATA`` with
reason "Invalid signature") every unsigned or wrongly signed message; pymavlink counts them in
``conn.mav.signing`` and :func:`signing_counts` reads them out. Without a key nothing changes.

Use::

    key = load_signing_key(args.signing_key_file)   # None: signing off
    if key is not None:
        enable_signing(conn, key)
"""

from __future__ import annotations

import argparse
import hashlib
import os
import time
from collections.abc import Mapping
from pathlib import Path

from companion.core.errors import UserError

ENV_VAR = "TUAV_SIGNING_KEY"
KEY_FILE_OPTION = "--signing-key-file"
SIGNING_EPOCH_UNIX_S = 1420070400  # MAVLink signing timestamps count 10 us units since 2015-01-01


def derive_secret(raw: bytes) -> bytes:
    """The 32-byte MAVLink signing secret for a key text: sha256 of the stripped bytes."""
    data = raw.strip()
    if not data:
        raise ValueError("empty signing key")
    return hashlib.sha256(data).digest()


def load_signing_key(key_file: str | os.PathLike | None = None,
                     env: Mapping[str, str] | None = None) -> bytes | None:
    """The secret from ``key_file`` if given, else from ``$TUAV_SIGNING_KEY``, else None (off).

    Raises UserError for a missing, unreadable or empty key file or an empty variable; the
    message never contains the key.
    """
    env = os.environ if env is None else env
    if key_file is not None:
        p = Path(key_file)
        try:
            raw = p.read_bytes()
        except FileNotFoundError:
            raise UserError(f"{p}: signing key file not found ({KEY_FILE_OPTION})") from None
        except OSError as e:
            raise UserError(f"{p}: cannot read signing key file: {e.strerror or e}") from None
        if not raw.strip():
            raise UserError(f"{p}: signing key file is empty (expected a passphrase or key bytes)")
        return derive_secret(raw)
    value = env.get(ENV_VAR)
    if value is None:
        return None
    if not value.strip():
        raise UserError(f"${ENV_VAR} is set but empty (unset it to fly unsigned)")
    return derive_secret(value.encode("utf-8"))


def _reject_unsigned(_mav, _msg_id: int) -> bool:
    # No exceptions: an unsigned message of any type is dropped (and counted by pymavlink).
    return False


def enable_signing(conn, secret: bytes, link_id: int | None = None) -> None:
    """Sign outgoing messages on a pymavlink connection and drop unsigned/badly signed ones."""
    if len(secret) != 32:
        raise ValueError("a MAVLink signing secret is 32 bytes")
    conn.setup_signing(secret, sign_outgoing=True, allow_unsigned_callback=_reject_unsigned, link_id=link_id)


def signing_timestamp_now() -> int:
    """The current MAVLink signing timestamp (10 us units since 2015-01-01 UTC)."""
    return int((max(time.time(), SIGNING_EPOCH_UNIX_S) - SIGNING_EPOCH_UNIX_S) * 100_000)


def sign_encoder(mav, secret: bytes, link_id: int) -> None:
    """Sign what a bare pymavlink encoder (``mavlink.MAVLink``, no connection) sends on ``link_id``;
    what it receives is checked by the connection it writes to (:func:`enable_signing`)."""
    if len(secret) != 32:
        raise ValueError("a MAVLink signing secret is 32 bytes")
    s = mav.signing
    s.secret_key = secret
    s.sign_outgoing = True
    s.link_id = link_id
    s.timestamp = signing_timestamp_now()


def keep_signing_clock(mav) -> None:
    """Before sending: the signing timestamp never lags real time (pymavlink only counts it up by
    one per message, and a receiver refuses timestamps more than a minute old)."""
    s = mav.signing
    if s.sign_outgoing:
        s.timestamp = max(s.timestamp, signing_timestamp_now())


def signing_enabled(conn) -> bool:
    return getattr(conn.mav.signing, "secret_key", None) is not None


def signing_counts(conn) -> dict[str, int]:
    """Counters of a connection's signing state (all 0 with signing off).

    ``rejected`` = every message dropped: unsigned ones plus those with a bad signature or a
    replayed timestamp (pymavlink passes both through the unsigned callback, which refuses them).
    """
    s = conn.mav.signing
    rejected = int(s.reject_count)
    return {
        "signed_received": int(s.sig_count),
        "good_signature": int(s.goodsig_count),
        "bad_signature": int(s.badsig_count),
        "unsigned_rejected": max(0, rejected - int(s.badsig_count)),
        "rejected": rejected,
    }


def add_signing_argument(parser: argparse.ArgumentParser) -> None:
    """``--signing-key-file F`` (the only way besides $TUAV_SIGNING_KEY; no key value on the CLI)."""
    parser.add_argument(
        KEY_FILE_OPTION, dest="signing_key_file", metavar="FILE", default=None,
        help=f"MAVLink 2 signing key file (secret = sha256 of its stripped content); "
             f"default: ${ENV_VAR} if set, else unsigned")
