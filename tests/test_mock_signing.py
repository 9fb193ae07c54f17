"""MAVLink 2 signing in the mock vehicle: signs what it sends, drops unsigned or wrongly signed
messages (counted), and never writes the key anywhere."""

from __future__ import annotations

import os

from mock_vehicle_support import Client, mock_in_thread, mock_process

from companion.mavlink import mavlink
from companion.signing import derive_secret, enable_signing
from sim.standins.netutil import free_udp_port

KEY_TEXT = b"correct horse battery staple"
SECRET = derive_secret(KEY_TEXT)


def test_signed_client_accepted_unsigned_and_wrong_key_ignored():
    with mock_in_thread("ardupilot", speedup=5.0, signing_key=SECRET) as (srv, url):
        good = Client(url)
        enable_signing(good.conn, SECRET)
        try:
            hb = good.wait_heartbeat()
            assert hb is not None and hb.get_signed()  # the vehicle signs what it sends
            assert good.set_mode("GUIDED").result == mavlink.MAV_RESULT_ACCEPTED
            # an unsigned injector on the same link tries to arm: ignored, counted
            for _ in range(5):
                good.conn.mav.signing.sign_outgoing = False
                good.conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            good.conn.mav.signing.sign_outgoing = True
            # and one with the wrong key
            wrong = derive_secret(b"not the key")
            good.conn.mav.signing.secret_key = wrong
            good.conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            good.conn.mav.signing.secret_key = SECRET
            # the real one (signed) still works
            assert good.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION).result == 0
            assert not srv.vehicle.armed
        finally:
            good.close()
    assert srv.bad_frames.get("bad_signature_or_unsigned", 0) >= 6
    counts = srv.stats()["signing"][0]
    assert counts["rejected"] >= 6 and counts["good_signature"] > 0
    assert srv.vehicle.counters["commands"] == 2  # only the signed DO_SET_MODE and REQUEST_MESSAGE


def test_unsigned_client_cannot_command_a_signing_vehicle():
    with mock_in_thread("px4", speedup=5.0, signing_key=SECRET) as (srv, url):
        c = Client(url)  # no key: pymavlink accepts signed frames it cannot check
        try:
            assert c.wait_heartbeat() is not None
            assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=1.0) is None
        finally:
            c.close()
    assert not srv.vehicle.armed and srv.vehicle.counters["commands"] == 0


def test_key_from_env_and_never_logged(tmp_path):
    port = free_udp_port()
    events = tmp_path / "ev.jsonl"
    env_key = "tuav-test-passphrase-123"
    old = os.environ.get("TUAV_SIGNING_KEY")
    os.environ["TUAV_SIGNING_KEY"] = env_key  # the child inherits it
    try:
        with mock_process("--link", f"udpout:127.0.0.1:{port}", "--speedup", "5", "--events", str(events),
                          stderr_path=tmp_path / "stderr.txt") as p:
            c = Client(f"udpin:127.0.0.1:{port}")
            enable_signing(c.conn, derive_secret(env_key.encode()))
            try:
                hb = c.wait_heartbeat(10)
                assert hb is not None and hb.get_signed()
                ack = c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            finally:
                c.close()
            p.terminate()
            assert p.wait(10) == 0
    finally:
        if old is None:
            os.environ.pop("TUAV_SIGNING_KEY", None)
        else:
            os.environ["TUAV_SIGNING_KEY"] = old
    secret = derive_secret(env_key.encode())
    for f in (events, tmp_path / "stderr.txt"):
        text = f.read_bytes()
        assert env_key.encode() not in text and secret.hex().encode() not in text and secret not in text
    assert b'"signing":true' in events.read_bytes()
