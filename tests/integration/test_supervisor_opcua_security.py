"""The supervisor's OPC UA server with Basic256Sha256 against asyncua clients of the
test's own: the server's certificate generated into its folder on first start and
kept, a trusted-clients folder (a client certificate not in it is refused, one in
it connects, Sign and SignAndEncrypt), a wrong password refused on a secure
channel, no unsecured endpoint when None is not offered."""

from __future__ import annotations

import contextlib
import dataclasses
import shutil
import socket
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import pytest_asyncio
from asyncua import Client, ua
from asyncua.crypto.cert_gen import setup_self_signed_certificate
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from cryptography.x509.oid import ExtendedKeyUsageOID

from bus.messages import SupervisorState as S
from supervisor.opcua_server import (
    GENERATED_CERT,
    NAMESPACE_URI,
    OpcUaConfig,
    SupervisorOpcServer,
)
from supervisor.state_machine import Command, CommandResult

pytestmark = [pytest.mark.timeout(90), pytest.mark.asyncio(loop_scope="module")]

USER, PASSWORD = "operator", "hydraulics-2x"
SECURE = ("Basic256Sha256_SignAndEncrypt", "Basic256Sha256_Sign")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


CALLS: list[Command] = []


async def accept(cmd: Command) -> CommandResult:
    CALLS.append(cmd)
    return CommandResult(cmd, True, "ok", S.OFF)


@dataclass
class ClientCert:
    uri: str
    cert: Path
    key: Path


async def client_cert(folder: Path, name: str) -> ClientCert:
    """A client's own self-signed application certificate (its URI in the SAN)."""
    folder.mkdir(parents=True, exist_ok=True)
    uri = f"urn:twinrig:test:{name}"
    cert, key = folder / f"{name}.der", folder / f"{name}.pem"
    await setup_self_signed_certificate(key, cert, uri, "localhost",
                                        [ExtendedKeyUsageOID.CLIENT_AUTH],
                                        {"commonName": name})
    return ClientCert(uri, cert, key)


@dataclass
class Served:
    server: SupervisorOpcServer
    pki: Path
    trusted: ClientCert
    stranger: ClientCert

    @property
    def url(self) -> str:
        return self.server.endpoint

    async def client(self, who: ClientCert | None, mode: ua.MessageSecurityMode,
                     user: str | None = USER, password: str = PASSWORD,
                     url: str | None = None) -> Client:
        c = Client(url or self.url, timeout=5)
        if who is not None:
            c.application_uri = who.uri
            await c.set_security(SecurityPolicyBasic256Sha256, str(who.cert), str(who.key),
                                 server_certificate=str(self.pki / GENERATED_CERT), mode=mode)
        if user is not None:
            c.set_user(user)
            c.set_password(password)
        return c


@pytest_asyncio.fixture(loop_scope="module", scope="module")
async def served(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[Served]:
    root = tmp_path_factory.mktemp("opcua")
    pki = root / "pki"
    trusted = await client_cert(root / "clients", "trusted")
    stranger = await client_cert(root / "clients", "stranger")
    (pki / "trusted").mkdir(parents=True)
    shutil.copy(trusted.cert, pki / "trusted" / trusted.cert.name)
    config = OpcUaConfig.from_mapping({
        "port": free_port(), "security": list(SECURE), "pki_dir": str(pki),
        "users": [{"name": USER, "password": PASSWORD}]})
    server = SupervisorOpcServer(config, accept)
    await server.start()
    try:
        yield Served(server, pki, trusted, stranger)
    finally:
        await server.stop()


async def _state(c: Client) -> str:
    ns = await c.get_namespace_index(NAMESPACE_URI)
    return str(await c.get_node(ua.NodeId("Supervisor.StateName", ns)).read_value())


@pytest.mark.parametrize("mode", [ua.MessageSecurityMode.SignAndEncrypt,
                                  ua.MessageSecurityMode.Sign])
async def test_a_trusted_client_connects_signed_and_encrypted(served: Served,
                                                              mode: ua.MessageSecurityMode
                                                              ) -> None:
    c = await served.client(served.trusted, mode)
    async with c:
        assert await _state(c) == "OFF"
        assert c.security_policy.Mode == mode


async def test_an_untrusted_client_certificate_is_refused(served: Served) -> None:
    c = await served.client(served.stranger, ua.MessageSecurityMode.SignAndEncrypt)
    with pytest.raises(ua.uaerrors.BadCertificateUntrusted):
        await c.connect()
    with contextlib.suppress(Exception):
        await c.disconnect()


async def test_a_wrong_password_is_refused_on_a_secure_channel(served: Served) -> None:
    c = await served.client(served.trusted, ua.MessageSecurityMode.SignAndEncrypt,
                            password="wrong")
    with pytest.raises(ua.uaerrors.BadUserAccessDenied):
        await c.connect()
    with contextlib.suppress(Exception):
        await c.disconnect()


async def test_no_unsecured_endpoint_when_none_is_not_offered(served: Served) -> None:
    probe = Client(served.url, timeout=5)
    endpoints = await probe.connect_and_get_server_endpoints()
    modes = {(e.SecurityPolicyUri.rsplit("#", 1)[-1], e.SecurityMode) for e in endpoints}
    assert modes == {("Basic256Sha256", ua.MessageSecurityMode.SignAndEncrypt),
                     ("Basic256Sha256", ua.MessageSecurityMode.Sign)}


async def test_an_unsecured_channel_gets_no_session(served: Served) -> None:
    """asyncua opens an unsecured channel for discovery whatever the policies; a client
    that goes on to a session on it (step by step, past its own endpoint check) is
    refused at activation, and nothing else is served on it."""
    calls_before = len(CALLS)
    c = Client(served.url, timeout=5)
    await c.connect_socket()
    try:
        await c.send_hello()
        await c.open_secure_channel()
        with contextlib.suppress(ua.UaError):  # the client's own check; the server made one
            await c.create_session()
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):
            await c.activate_session()
        with pytest.raises(ua.uaerrors.BadSessionNotActivated):
            await c.get_node(ua.NodeId(ua.ObjectIds.Server_ServerStatus_State)).read_value()
    finally:
        c.disconnect_socket()
    assert len(CALLS) == calls_before


async def test_the_generated_certificate_is_kept_across_starts(served: Served) -> None:
    cert = served.pki / GENERATED_CERT
    first = cert.read_bytes()
    again = SupervisorOpcServer(dataclasses.replace(served.server.config, port=free_port()),
                                accept)
    await again.start()
    try:
        assert again.certificate_path == cert and cert.read_bytes() == first
        c = await served.client(served.trusted, ua.MessageSecurityMode.SignAndEncrypt,
                                url=again.endpoint)
        async with c:
            assert await _state(c) == "OFF"
    finally:
        await again.stop()


async def test_the_roles_hold_on_a_secure_channel(served: Served) -> None:
    mode = ua.MessageSecurityMode.SignAndEncrypt
    anonymous = await served.client(served.trusted, mode, user=None)
    async with anonymous:
        ns = await anonymous.get_namespace_index(NAMESPACE_URI)
        sup = anonymous.get_node(ua.NodeId("Supervisor", ns))
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):
            await sup.call_method(ua.NodeId("Supervisor.EStop", ns))
    operator = await served.client(served.trusted, mode)
    async with operator:
        sup = operator.get_node(ua.NodeId("Supervisor", ns))
        assert await sup.call_method(ua.NodeId("Supervisor.EStop", ns)) == "ok"
    assert CALLS[-1] == Command.estop()
