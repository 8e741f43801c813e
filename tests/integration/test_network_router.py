"""`twinrig router`: the emulator and the controller as clients of a Zenoh
router (they cannot reach each other but through it) run the lockstep
experiment of the in-process loop, bit for bit; the router stops on SIGTERM;
with --auth it admits only its users; with TLS only clients that trust its
certificate (generated here), and Python's ssl module checks the handshake."""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import signal
import socket
import ssl
import subprocess
import time
from functools import cache
from pathlib import Path

import can
import pytest

from bus.transport import open_bus
from controller.paramsets import law_base
from runtime.output import read_csv
from tests.integration.runtime_helpers import free_port, read_until, reaped, twinrig
from twinrig.closedloop import RunResult, RunSpec, run
from twinrig.experiments import cut_run
from twinrig.identification import identify_both

pytestmark = pytest.mark.timeout(180)

DURATION_S = 2.0


@cache
def inprocess_cut(duration_s: float) -> RunResult:
    ident = identify_both("physics", 0)
    th1, th2 = ident[1].theta, ident[2].theta
    spec = RunSpec("step", sync="ladrc", law=law_base("tuned", th1, th2), param_set="tuned")
    return cut_run(run(spec, th1, th2), duration_s)


def stop_within(proc: subprocess.Popen[str], seconds: float) -> float:
    """SIGTERM by pid; the time it took to exit (fails past ``seconds``)."""
    t0 = time.monotonic()
    os.kill(proc.pid, signal.SIGTERM)
    proc.wait(seconds)
    return time.monotonic() - t0


def test_lockstep_through_the_router_equals_the_inprocess_run(tmp_path: Path) -> None:
    port = free_port()
    router = twinrig("router", "--port", str(port))
    with reaped(router):
        ready = read_until(router, "READY router", 30)
        assert f"listen=tcp/127.0.0.1:{port}" in ready
        url = f"zenoh:routed?mode=client&connect=tcp/127.0.0.1:{port}"
        out = tmp_path / "routed"
        exp = twinrig("experiment", "step", "--duration", str(DURATION_S), "--transport", url,
                      "--out", str(out))
        with reaped(exp):
            _, err = exp.communicate(timeout=150)
        assert exp.returncode == 0, err
        took = stop_within(router, 1.0)
        assert read_until(router, "STOPPED router", 5)
    assert router.returncode == 0 and took < 1.0
    # both processes were the router's clients: a client reaches others only through it
    assert json.loads((out / "bus.json").read_text()) == {
        "interface": "zenoh", "channel": "routed", "mode": "client",
        "connect": [f"tcp/127.0.0.1:{port}"]}
    m = json.loads((out / "metrics.json").read_text())
    ref = inprocess_cut(DURATION_S)
    assert m["timing"]["ticks"] == round(DURATION_S / 0.005)
    for key in ("sync_error", "tracking_error", "deadzone_estimate"):
        assert m[key] == ref.metrics[key], key  # bit for bit
    trace = read_csv(out / "trace.csv")
    for col in ("y1_m", "y2_m", "v1_v", "v2_v", "u_e_v"):
        assert (trace[col] == ref.trace[col]).all(), col


def test_router_refuses_a_taken_port_in_one_line() -> None:
    port = free_port()
    first = twinrig("router", "--port", str(port))
    with reaped(first):
        read_until(first, "READY router", 30)
        second = twinrig("router", "--port", str(port))
        with reaped(second):
            _, err = second.communicate(timeout=30)
        assert second.returncode == 2
        assert err.count("\n") == 1 and "Address already in use" in err, err
        stop_within(first, 1.0)


def test_a_router_with_auth_routes_only_for_its_users(tmp_path: Path) -> None:
    """``twinrig router --auth``: buses with a user:password of its file exchange
    frames through it; a wrong password is refused, in one line."""
    users = tmp_path / "users"
    users.write_text("emulator:pw-e\ncontroller:pw-c\n")
    (tmp_path / "e").write_text("emulator:pw-e\n")
    (tmp_path / "c").write_text("controller:pw-c\n")
    (tmp_path / "bad").write_text("controller:guess\n")
    port = free_port()
    router = twinrig("router", "--port", str(port), "--auth", str(users))
    with reaped(router):
        read_until(router, "READY router", 30)
        url = f"zenoh:auth?mode=client&connect=tcp/127.0.0.1:{port}&auth="
        with open_bus(url + str(tmp_path / "e")) as em, open_bus(url + str(tmp_path / "c")) as co:
            assert co.wait_for_peers(1, timeout=10)  # type: ignore[attr-defined]
            em.send(can.Message(arbitration_id=0x30, data=b"\x07", is_extended_id=False))
            msg = co.recv(5)
            assert msg is not None and bytes(msg.data) == b"\x07"
        with pytest.raises(can.CanInitializationError) as info:
            open_bus(url + str(tmp_path / "bad"))
        assert "\n" not in str(info.value) and "user:password" in str(info.value)
        stop_within(router, 1.0)
    bad_file = tmp_path / "nocolon"
    bad_file.write_text("just-a-name\n")
    with pytest.raises(can.CanInitializationError, match="user:password"):
        open_bus(url + str(bad_file))


def _certificates(folder: Path) -> dict[str, Path]:
    """A CA, a router certificate it signed (subjectAltName 127.0.0.1) and its
    key, a client certificate it signed (``client``, ``client_key``), another
    CA and a client certificate that one signed (``intruder``,
    ``intruder_key``): PEM files in ``folder``."""
    from cryptography import x509  # imported here: only this test makes certificates
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.UTC)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def build(subject: str, issuer: x509.Name, public: ec.EllipticCurvePublicKey,
              ca: bool, client: bool = False) -> x509.CertificateBuilder:
        b = (x509.CertificateBuilder().subject_name(name(subject)).issuer_name(issuer)
             .public_key(public).serial_number(x509.random_serial_number())
             .not_valid_before(now - datetime.timedelta(minutes=5))
             .not_valid_after(now + datetime.timedelta(days=1))
             .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
        if ca:
            return b.add_extension(x509.KeyUsage(
                digital_signature=True, key_cert_sign=True, crl_sign=True,
                content_commitment=False, key_encipherment=False, data_encipherment=False,
                key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
        if client:
            return b.add_extension(x509.ExtendedKeyUsage(
                [x509.oid.ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
        return b.add_extension(x509.SubjectAlternativeName(
            [x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]), critical=False)

    files = {}
    keys = {n: ec.generate_private_key(ec.SECP256R1())
            for n in ("ca", "other", "router", "client", "intruder")}
    for n in ("ca", "other"):
        cert = build(f"twinrig test {n}", name(f"twinrig test {n}"), keys[n].public_key(),
                     ca=True).sign(keys[n], hashes.SHA256())
        files[n] = folder / f"{n}.pem"
        files[n].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    router_cert = build("twinrig router", name("twinrig test ca"), keys["router"].public_key(),
                        ca=False).sign(keys["ca"], hashes.SHA256())
    files["cert"] = folder / "router.pem"
    files["cert"].write_bytes(router_cert.public_bytes(serialization.Encoding.PEM))
    files["key"] = folder / "router.key"
    files["key"].write_bytes(keys["router"].private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()))
    files["key"].chmod(0o600)
    for n, signer in (("client", "ca"), ("intruder", "other")):
        cert = build(f"twinrig {n}", name(f"twinrig test {signer}"), keys[n].public_key(),
                     ca=False, client=True).sign(keys[signer], hashes.SHA256())
        files[n] = folder / f"{n}.pem"
        files[n].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        files[f"{n}_key"] = folder / f"{n}.key"
        files[f"{n}_key"].write_bytes(keys[n].private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption()))
    return files


def test_a_tls_router_carries_the_run_for_clients_that_trust_it(tmp_path: Path) -> None:
    """``twinrig router --listen tls/... --tls-cert --tls-key``: Python's own
    ``ssl`` client verifies its certificate with the CA (TLS 1.3, the router's
    name) and fails with another CA; the lockstep run through it, both
    processes connecting with ``tls_ca=``, equals the in-process run bit for
    bit; a bus that trusts another CA, or none, is refused in one line."""
    pem = _certificates(tmp_path)
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = twinrig("router", "--listen", endpoint, "--tls-cert", str(pem["cert"]),
                     "--tls-key", str(pem["key"]))
    with reaped(router):
        assert f"listen={endpoint}" in read_until(router, "READY router", 30)
        # an independent TLS client: the port speaks TLS with the CA's certificate
        ctx = ssl.create_default_context(cafile=str(pem["ca"]))
        with socket.create_connection(("127.0.0.1", port), timeout=10) as raw, \
                ctx.wrap_socket(raw, server_hostname="127.0.0.1") as tls:
            assert tls.version() == "TLSv1.3"
            subject = dict(x[0] for x in tls.getpeercert()["subject"])
            assert subject["commonName"] == "twinrig router"
        other = ssl.create_default_context(cafile=str(pem["other"]))
        with socket.create_connection(("127.0.0.1", port), timeout=10) as raw, \
                pytest.raises(ssl.SSLCertVerificationError):
            other.wrap_socket(raw, server_hostname="127.0.0.1")

        url = f"zenoh:tls?mode=client&connect={endpoint}&tls_ca={pem['ca']}"
        out = tmp_path / "run"
        exp = twinrig("experiment", "step", "--duration", str(DURATION_S), "--transport", url,
                      "--out", str(out))
        with reaped(exp):
            _, err = exp.communicate(timeout=150)
        assert exp.returncode == 0, err
        for ca in (f"&tls_ca={pem['other']}", ""):
            with pytest.raises(can.CanInitializationError) as info:
                open_bus(f"zenoh:tls?mode=client&connect={endpoint}{ca}")
            assert "\n" not in str(info.value) and "tls_ca" in str(info.value)
        stop_within(router, 1.0)
    assert json.loads((out / "bus.json").read_text()) == {
        "interface": "zenoh", "channel": "tls", "mode": "client", "connect": [endpoint],
        "tls_ca": str(pem["ca"])}
    m = json.loads((out / "metrics.json").read_text())
    ref = inprocess_cut(DURATION_S)
    for key in ("sync_error", "tracking_error", "deadzone_estimate"):
        assert m[key] == ref.metrics[key], key


def test_tls_router_options_are_one_line_errors(tmp_path: Path) -> None:
    pem = _certificates(tmp_path)
    port = free_port()
    cases = [
        (["--listen", f"tls/127.0.0.1:{port}"], "needs --tls-cert and --tls-key"),
        (["--port", str(port), "--tls-cert", str(pem["cert"]), "--tls-key", str(pem["key"])],
         "need a tls/ endpoint"),
        (["--listen", f"tls/127.0.0.1:{port}", "--tls-cert", str(tmp_path / "missing.pem"),
          "--tls-key", str(pem["key"])], "No such file"),
    ]
    for args, expected in cases:
        proc = twinrig("router", *args)
        with reaped(proc):
            _, err = proc.communicate(timeout=30)
        assert proc.returncode == 2 and err.count("\n") == 1 and expected in err, (args, err)
    with pytest.raises(can.CanInitializationError, match="No such file"):
        open_bus(f"zenoh:x?mode=client&connect=tls/127.0.0.1:{port}&tls_ca={tmp_path}/none")


def test_a_mutual_tls_router_admits_only_certificates_of_its_client_ca(tmp_path: Path) -> None:
    """``--tls-client-ca``: buses with a certificate that CA signed
    (``tls_cert``/``tls_key``) exchange frames through the router; one with
    none, or with one another CA signed, is refused in one line."""
    pem = _certificates(tmp_path)
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = twinrig("router", "--listen", endpoint, "--tls-cert", str(pem["cert"]),
                     "--tls-key", str(pem["key"]), "--tls-client-ca", str(pem["ca"]))
    with reaped(router):
        read_until(router, "READY router", 30)
        url = f"zenoh:mtls?mode=client&connect={endpoint}&tls_ca={pem['ca']}"
        mine = f"{url}&tls_cert={pem['client']}&tls_key={pem['client_key']}"
        with open_bus(mine) as em, open_bus(mine) as co:
            assert co.wait_for_peers(1, timeout=10)  # type: ignore[attr-defined]
            em.send(can.Message(arbitration_id=0x30, data=b"\x09", is_extended_id=False))
            msg = co.recv(5)
            assert msg is not None and bytes(msg.data) == b"\x09"
        intruder = f"{url}&tls_cert={pem['intruder']}&tls_key={pem['intruder_key']}"
        for refused in (url, intruder):
            with pytest.raises(can.CanInitializationError) as info:
                open_bus(refused)
            assert "\n" not in str(info.value) and "tls_ca" in str(info.value)
        stop_within(router, 1.0)
    with pytest.raises(can.CanInitializationError, match="go together"):
        open_bus(f"{url}&tls_cert={pem['client']}")
