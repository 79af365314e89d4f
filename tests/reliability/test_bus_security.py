"""The Zenoh bus against strangers: the station's session refuses other sessions' publications on its own
keys (Zenoh access control), and between hosts the bus runs over TLS with the station's certificate.

Real Zenoh sessions in this process, connected over TCP / TLS on loopback; certificates made for the test.
"""

from __future__ import annotations

import datetime
import json
import time
from pathlib import Path

import zenoh

from groundstation.io.bus import Bus, BusConfig
from groundstation.lab.net import free_port


def _session(connect: str, extra: dict[str, object] | None = None):  # type: ignore[no-untyped-def]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    for key, value in (extra or {}).items():
        conf.insert_json5(key, json.dumps(value))
    return zenoh.open(conf)


def _wait(cond, timeout_s: float = 5.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not cond():
        time.sleep(0.05)
    return bool(cond())


def test_a_stranger_cannot_publish_on_the_stations_keys_but_another_vehicle_can_on_its_own() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    station = Bus("tombo1", BusConfig(listen=[endpoint], protect_vehicle="tombo1"))
    got: list[str] = []
    sub = station.session.declare_subscriber("tombo/**", lambda s: got.append(str(s.key_expr)))
    stranger = _session(endpoint)
    try:
        time.sleep(1.0)  # the stranger's session is joined
        for _ in range(5):
            stranger.put("tombo/tombo1/detector/event", b'{"v": 1, "fake": true}')
            stranger.put("tombo/tombo2/state", b'{"v": 1}')  # a second vehicle of a fleet, on its own keys
            station.publish("health", {"ok": True})
            time.sleep(0.1)
        assert _wait(lambda: "tombo/tombo2/state" in got and "tombo/tombo1/health" in got)
        time.sleep(0.3)
        assert "tombo/tombo1/detector/event" not in got, "the stranger's fake detection got through"
    finally:
        sub.undeclare()
        stranger.close()
        station.close()
    # Without the protection the same put is received: the test above tests the ACL, not the setup.
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    open_station = Bus("tombo1", BusConfig(listen=[endpoint]))
    got.clear()
    sub = open_station.session.declare_subscriber("tombo/**", lambda s: got.append(str(s.key_expr)))
    stranger = _session(endpoint)
    try:
        time.sleep(1.0)
        for _ in range(5):
            stranger.put("tombo/tombo1/detector/event", b"{}")
            time.sleep(0.1)
        assert _wait(lambda: "tombo/tombo1/detector/event" in got)
    finally:
        sub.undeclare()
        stranger.close()
        open_station.close()


def _certificates(tmp: Path) -> tuple[Path, Path, Path]:
    """A CA and a certificate for localhost signed by it (what `minica localhost` makes)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "tombo test CA")])
    ca = (
        x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(ca_key, hashes.SHA256())
    )  # fmt: skip
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")]))
        .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost")]), critical=False)
        .sign(ca_key, hashes.SHA256())
    )  # fmt: skip
    paths = tmp / "ca.pem", tmp / "station.pem", tmp / "station-key.pem"
    paths[0].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    paths[1].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    paths[2].write_bytes(
        key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )
    return paths


def test_between_hosts_the_bus_runs_over_tls_and_a_client_without_the_ca_gets_nothing(tmp_path: Path) -> None:
    ca, cert, key = _certificates(tmp_path)
    station_file = tmp_path / "zenoh-station.json5"  # what docs/live.md tells a lab to write
    station_file.write_text(
        json.dumps({"transport": {"link": {"tls": {"listen_certificate": str(cert), "listen_private_key": str(key)}}}})
    )
    port = free_port()
    station = Bus("tombo1", BusConfig(listen=[f"tls/localhost:{port}"], base_file=str(station_file)))
    trusted_got: list[str] = []
    stranger_got: list[str] = []
    trusted = _session(f"tls/localhost:{port}", {"transport/link/tls/root_ca_certificate": str(ca)})
    untrusted = _session(f"tls/localhost:{port}")  # the system's roots: the station's CA is not among them
    subs = [
        trusted.declare_subscriber("tombo/**", lambda s: trusted_got.append(str(s.key_expr))),
        untrusted.declare_subscriber("tombo/**", lambda s: stranger_got.append(str(s.key_expr))),
    ]
    try:
        time.sleep(1.0)
        for _ in range(10):
            station.publish("health", {"ok": True})
            time.sleep(0.1)
        assert _wait(lambda: "tombo/tombo1/health" in trusted_got)
        assert not stranger_got, "a session that cannot verify the station's certificate got data"
    finally:
        for s in subs:
            s.undeclare()
        trusted.close()
        untrusted.close()
        station.close()
