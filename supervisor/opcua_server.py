# asyncua annotates NodeId / StatusCode arguments with NewTypes (ua.String, ua.Int16, ...) and
# re-exports names implicitly, so plain str / int arguments and ``ua.ObjectIds`` fail mypy here.
# mypy: disable-error-code="arg-type,attr-defined"
"""The supervisor's OPC UA server (asyncua): the tags an operator reads, the commands it may call.

Endpoint ``opc.tcp://127.0.0.1:4840`` by default: the server listens on the
configured host only (loopback unless the config says otherwise). Security
policies (``OpcUaConfig.security``): ``None`` (the loopback default; refused
on any other host unless ``allow_none_remote``), ``Basic256Sha256_Sign`` and
``Basic256Sha256_SignAndEncrypt``, with the server's certificate (configured,
or generated into ``pki_dir`` on first start and kept) and a trusted-clients
folder: a client certificate not in it is refused at session creation
(asyncua's ``CertificateValidator``). asyncua opens an unsecured channel for
discovery whatever the policies, and on it no permission ruleset applies; when
``None`` is not offered a session on such a channel is refused at activation.

Access, enforced per request by a permission ruleset (asyncua's
``PermissionRuleset``) on the role the user manager assigns at session
activation:

* anonymous sessions (if ``anonymous_read``): browse, read, subscribe.
  Write and Call requests are refused with BadUserAccessDenied.
* a user from the config (user name + SHA-256 of the password, compared in
  constant time): browse, read, subscribe and call the command methods. No
  tag is writable, so writes fail for users too (BadUserAccessDenied from
  the tags' access level); commands are methods so that a refused command
  returns a status (BadInvalidState) instead of a silently written value.
* wrong credentials: the session is refused at activation.

Address space, under ``Objects/Twinrig`` in namespace
``urn:twinrig:supervisor``; string node ids ``ns=<idx>;s=<path with dots>``
(e.g. ``Supervisor.State``)::

    Supervisor/  State (Int32, bus.messages.SupervisorState), StateName, Phase,
                 Profile, Profiles (String[]), ProfileTime_s, ScanCount,
                 EStopPressed, LastCommand, LastResult
                 methods Start(), Stop(), Reset(), EStop(), SelectProfile(Name)
    Alarms/      Active (String[] of latched alarm names)
                 <NAME>/Latched (Boolean), <NAME>/TripTime_s (Double, NaN = none),
                 <NAME>/Text, for every name in supervisor.interlocks.ALARM_NAMES
    Axis1/, Axis2/
                 Position_m, SupplyPressure_Pa, ChamberA_Pa, ChamberB_Pa,
                 DeadZone (Double[4]: m_r, m_r b_r, m_l, m_l b_l, Eq. 30),
                 DI: PumpRunning, PressureOk, LimitMin, LimitMax, AmpEnabled
                 DO: MotorContactor, UnloadValveClosed, AmpEnable
    Sync/        Error_m (y1 - y2), ErrorLimit_m
    Timing/      ScanPeriod_s, ScanLatenessP50_s, ScanLatenessP99_s,
                 ScanLatenessMax_s, MissedScans, HeartbeatAgeEmulator_s,
                 HeartbeatAgeController_s

Unknown values are NaN. ``publish`` / ``write_tags`` write only values that
changed (the values: ``supervisor.opcua_tags``). The server does not step the
state machine: a method call hands its ``Command`` to ``on_command`` (the scan
loop, which applies it at its next scan) and returns that scan's result. The
supervisor runs it in a process of its own (``supervisor.opcua_child``), so
that its sessions and collections never run in the scan.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Awaitable, Callable, Mapping
from pathlib import Path
from typing import Any

from asyncua import Node, Server, ua
from asyncua.crypto.cert_gen import setup_self_signed_certificate
from asyncua.crypto.permission_rules import (
    USER_TYPES,
    PermissionRuleset,
    User,
    UserRole,
)
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions
from asyncua.server.user_managers import UserManager
from cryptography.x509.oid import ExtendedKeyUsageOID

from supervisor.inputs import SupervisorInputs
from supervisor.interlocks import ALARM_NAMES, BY_NAME, EVENTS_BY_NAME
from supervisor.opcua_config import (
    APPLICATION_URI,
    GENERATED_CERT,
    GENERATED_KEY,
    POLICY_NAMES,
    OpcUaConfig,
    OpcUser,
    is_loopback,
)
from supervisor.opcua_tags import tag_values
from supervisor.state_machine import Command, CommandResult, SupervisorOutputs
from supervisor.telemetry import Telemetry

log = logging.getLogger(__name__)

NAMESPACE_URI = "urn:twinrig:supervisor"
NAN = math.nan


#: The security policies the server can offer, by their config names.
POLICIES: Mapping[str, ua.SecurityPolicyType] = {
    "None": ua.SecurityPolicyType.NoSecurity,
    "Basic256Sha256_Sign": ua.SecurityPolicyType.Basic256Sha256_Sign,
    "Basic256Sha256_SignAndEncrypt": ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt,
}
assert tuple(POLICIES) == POLICY_NAMES

__all__ = ["APPLICATION_URI", "GENERATED_CERT", "GENERATED_KEY", "POLICIES", "OpcUaConfig",
           "OpcUser", "SupervisorOpcServer", "is_loopback"]


# ---------------------------------------------------------------------------- access


class _UserManager(UserManager):
    """Anonymous -> read-only role; a configured user with the right password -> User."""

    def __init__(self, config: OpcUaConfig) -> None:
        self._users = {u.name: u for u in config.users}
        self._anonymous = config.anonymous_read
        self._unsecured = "None" in config.security

    def get_user(self, iserver: object, username: str | None = None,
                 password: str | None = None, certificate: object = None) -> User | None:
        # asyncua passes the secure channel's client certificate whatever the token; X509
        # identity tokens are not offered, so no user name means an anonymous token.
        if not certificate and not self._unsecured:  # None or b"": no client certificate
            # an unsecured channel (asyncua opens one for discovery whatever the policies)
            # gets no session when None is not offered: on it no permission ruleset
            # applies, so an activated session could call every method
            log.warning("OPC UA: refused a session on an unsecured channel (SecurityPolicy "
                        "None is not offered)")
            return None
        if username is None:
            return User(role=UserRole.Anonymous) if self._anonymous else None
        user = self._users.get(username or "")
        if user is not None and password is not None and user.check(password):
            return User(role=UserRole.User, name=user.name)
        log.warning("OPC UA: refused user %r", username)
        return None


_WRITE_TYPES = {
    ua.NodeId(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary),
    ua.NodeId(ua.ObjectIds.CallRequest_Encoding_DefaultBinary),
}


class _OperatorRuleset(PermissionRuleset):
    """Anonymous: the user request types minus Write and Call. Users: all user request types.
    Admin is never handed out (remote admin stays disabled)."""

    def __init__(self) -> None:
        user = {ua.NodeId(t) for t in USER_TYPES}
        self._allowed = {
            UserRole.User: frozenset(user),
            UserRole.Anonymous: frozenset(user - _WRITE_TYPES),
            UserRole.Admin: frozenset(user),
        }

    def check_validity(self, user: User, action_type_id: ua.NodeId, body: object) -> bool:
        return action_type_id in self._allowed.get(user.role, frozenset())


async def _refuse_every_certificate(cert: object, app: ua.ApplicationDescription) -> None:
    raise ua.uaerrors.BadCertificateUntrusted


# ---------------------------------------------------------------------------- server

CommandHandler = Callable[[Command], Awaitable[CommandResult]]
VT = ua.VariantType


#: The most values a monitored item queues between two publishes (a client asking for
#: more, or for 0, gets this: its RevisedQueueSize says so).
MONITORED_ITEM_QUEUE = 1
#: Notification messages a subscription keeps for a client's republish until acknowledged.
UNACKED_MESSAGES = 10


class SupervisorOpcServer:
    """Tags and command methods of the supervisor; ``publish`` after each scan (or a few)."""

    def __init__(self, config: OpcUaConfig, on_command: CommandHandler,
                 profiles: tuple[str, ...] = (), sync_error_limit_m: float = NAN,
                 canopen_nodes: tuple[tuple[str, int], ...] = ()) -> None:
        self.config = config
        self._canopen = canopen_nodes
        self.on_command = on_command
        self._profiles = profiles
        self._sync_limit = sync_error_limit_m
        self._server: Server | None = None
        self._idx = 0
        self._nodes: dict[str, tuple[ua.NodeId, ua.VariantType]] = {}
        self._values: dict[str, object] = {}
        self.certificate_path: Path | None = None
        """The server's certificate file (secure policies): what a client pins."""

    @property
    def endpoint(self) -> str:
        return self.config.endpoint

    @property
    def namespace_index(self) -> int:
        return self._idx

    def node_id(self, path: str) -> ua.NodeId:
        """The node id of a tag or method by its path, e.g. ``"Supervisor.State"``."""
        return ua.NodeId(path, self._idx)

    async def __aenter__(self) -> SupervisorOpcServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        cfg = self.config
        server = Server(user_manager=_UserManager(cfg))
        # asyncua's limits are 10 000 values queued per monitored item and 5 000
        # unacknowledged messages per subscription: a client that reads slower than
        # the scan publishes grows this process's heap without bound (8 sessions on
        # every tag: 143 000 queued notifications after 40 s, full collections of
        # 60-130 ms). One value per item between two publishes (OPC UA's default
        # queue size) and a few messages kept for a republish.
        server.iserver.max_monitored_item_queue_size = MONITORED_ITEM_QUEUE
        server.iserver.max_unacked_messages_per_subscription = UNACKED_MESSAGES
        await server.init()
        server.set_endpoint(cfg.endpoint)
        server.set_server_name("twinrig supervisor")
        await server.set_application_uri(APPLICATION_URI)
        server.set_security_policy([POLICIES[p] for p in cfg.security],
                                   permission_ruleset=_OperatorRuleset())
        if cfg.secure:
            await self._secure(server)
        tokens: list[type] = [ua.UserNameIdentityToken]
        if self.config.anonymous_read:
            tokens.append(ua.AnonymousIdentityToken)
        server.set_identity_tokens(tokens)
        server.allow_remote_admin(False)
        self._idx = await server.register_namespace(NAMESPACE_URI)
        await self._build(server)
        await server.start()
        self._server = server
        log.info("OPC UA server on %s", self.config.endpoint)

    async def _secure(self, server: Server) -> None:
        """The server's certificate (configured, or generated into ``pki_dir`` on first
        start and kept) and the trust store every client certificate is checked against
        at session creation (asyncua's CertificateValidator: time, URI, key usage,
        trusted, not revoked)."""
        cfg = self.config
        if cfg.certificate:
            cert, key = Path(cfg.certificate), Path(cfg.private_key)
        else:
            pki = Path(cfg.pki_dir)
            if not pki.exists():  # the key is written before it can be chmod'ed: a closed folder
                pki.mkdir(parents=True, mode=0o700)
            cert, key = pki / GENERATED_CERT, pki / GENERATED_KEY
            host = cfg.host if not is_loopback(cfg.host) else "localhost"
            await setup_self_signed_certificate(
                key, cert, APPLICATION_URI, host, [ExtendedKeyUsageOID.SERVER_AUTH],
                {"commonName": "twinrig supervisor", "organizationName": "twinrig"})
            with contextlib.suppress(OSError):
                key.chmod(0o600)
        await server.load_certificate(str(cert))
        await server.load_private_key(str(key))
        trusted = Path(cfg.trusted_folder)
        trusted.mkdir(parents=True, exist_ok=True)
        if not any(p.suffix.lower() in (".der", ".pem") for p in trusted.iterdir()):
            # asyncua's TrustStore cannot be empty; no trusted client means none gets in
            log.warning("OPC UA: no client certificates in %s: every secure client is "
                        "refused until one is put there (and the supervisor restarted)",
                        trusted)
            server.set_certificate_validator(_refuse_every_certificate)
        else:
            store = TrustStore([trusted], [])
            await store.load()
            server.set_certificate_validator(CertificateValidator(
                CertificateValidatorOptions.TRUSTED_VALIDATION
                | CertificateValidatorOptions.PEER_CLIENT, store).validate)
        self.certificate_path = cert

    async def stop(self) -> None:
        if self._server is not None:
            server, self._server = self._server, None
            await server.stop()

    def listening(self) -> list[tuple[str, int]]:
        """(host, port) of every socket the server listens on."""
        if self._server is None or self._server.bserver is None:
            return []
        srv = self._server.bserver._server  # asyncio.Server of the binary transport
        return [s.getsockname()[:2] for s in srv.sockets] if srv is not None else []

    # ---- address space ----
    async def _build(self, server: Server) -> None:
        idx = self._idx
        root = await server.nodes.objects.add_object(ua.NodeId("Twinrig", idx),
                                                     ua.QualifiedName("Twinrig", idx))
        sup = await self._folder(root, "Supervisor")
        tags: tuple[tuple[str, object, ua.VariantType], ...] = (
            ("State", 0, VT.Int32), ("StateName", "OFF", VT.String), ("Phase", "", VT.String),
            ("Profile", "", VT.String), ("Profiles", list(self._profiles), VT.String),
            ("ProfileTime_s", NAN, VT.Double), ("ScanCount", 0, VT.Int64),
            ("EStopPressed", False, VT.Boolean), ("LastCommand", "", VT.String),
            ("LastResult", "", VT.String),
        )
        for name, value, vt in tags:
            await self._var(sup, f"Supervisor.{name}", value, vt)
        for name, cmd in (("Start", Command.start()), ("Stop", Command.stop()),
                          ("Reset", Command.reset()), ("EStop", Command.estop())):
            await sup.add_method(ua.NodeId(f"Supervisor.{name}", idx), ua.QualifiedName(name, idx),
                                 self._method(cmd), [], [VT.String])
        select = ua.Argument(Name="Name", DataType=ua.NodeId(ua.ObjectIds.String), ValueRank=-1,
                             Description=ua.LocalizedText("profile name"))
        await sup.add_method(ua.NodeId("Supervisor.SelectProfile", idx),
                             ua.QualifiedName("SelectProfile", idx), self._select_profile,
                             [select], [VT.String])

        alarms = await self._folder(root, "Alarms")
        await self._var(alarms, "Alarms.Active", [], VT.String)
        texts = {**{n: il.text for n, il in BY_NAME.items()},
                 **{n: ev.text for n, ev in EVENTS_BY_NAME.items()}}
        for name in ALARM_NAMES:
            obj = await alarms.add_object(ua.NodeId(f"Alarms.{name}", idx),
                                          ua.QualifiedName(name, idx))
            await self._var(obj, f"Alarms.{name}.Latched", False, VT.Boolean)
            await self._var(obj, f"Alarms.{name}.TripTime_s", NAN, VT.Double)
            await self._var(obj, f"Alarms.{name}.Text", texts[name], VT.String)

        for ax in (1, 2):
            obj = await self._folder(root, f"Axis{ax}")
            tags = (
                ("Position_m", NAN, VT.Double), ("SupplyPressure_Pa", NAN, VT.Double),
                ("ChamberA_Pa", NAN, VT.Double), ("ChamberB_Pa", NAN, VT.Double),
                ("DeadZone", [NAN] * 4, VT.Double),
                ("PumpRunning", False, VT.Boolean), ("PressureOk", False, VT.Boolean),
                ("LimitMin", False, VT.Boolean), ("LimitMax", False, VT.Boolean),
                ("AmpEnabled", False, VT.Boolean), ("MotorContactor", False, VT.Boolean),
                ("UnloadValveClosed", False, VT.Boolean), ("AmpEnable", False, VT.Boolean),
            )
            for name, value, vt in tags:
                await self._var(obj, f"Axis{ax}.{name}", value, vt)

        sync = await self._folder(root, "Sync")
        await self._var(sync, "Sync.Error_m", NAN, VT.Double)
        await self._var(sync, "Sync.ErrorLimit_m", self._sync_limit, VT.Double)
        timing = await self._folder(root, "Timing")
        tags = (
            ("ScanPeriod_s", NAN, VT.Double), ("ScanLatenessP50_s", NAN, VT.Double),
            ("ScanLatenessP99_s", NAN, VT.Double), ("ScanLatenessMax_s", NAN, VT.Double),
            ("MissedScans", 0, VT.Int64), ("HeartbeatAgeEmulator_s", NAN, VT.Double),
            ("HeartbeatAgeController_s", NAN, VT.Double),
        )
        for name, value, vt in tags:
            await self._var(timing, f"Timing.{name}", value, vt)
        if self._canopen:  # the CANopen network, as the supervisor hears it
            co = await self._folder(root, "CANopen")
            await self._var(co, "CANopen.Syncs", 0, VT.Int64)
            for role, nid in self._canopen:
                obj = await co.add_object(ua.NodeId(f"CANopen.{role}", idx),
                                          ua.QualifiedName(role, idx))
                for name, value, vt in (("NodeId", nid, VT.Int32), ("NmtState", "UNKNOWN",
                                        VT.String), ("HeartbeatAge_s", NAN, VT.Double),
                                        ("BootUps", 0, VT.Int64), ("EmcyCount", 0, VT.Int64),
                                        ("LastEmcy", 0, VT.Int32)):
                    await self._var(obj, f"CANopen.{role}.{name}", value, vt)

    async def _folder(self, parent: Node, name: str) -> Node:
        return await parent.add_object(ua.NodeId(name, self._idx),
                                       ua.QualifiedName(name, self._idx))

    async def _var(self, parent: Node, path: str, value: object, vt: ua.VariantType) -> None:
        nodeid = ua.NodeId(path, self._idx)
        await parent.add_variable(nodeid, ua.QualifiedName(path.rsplit(".", 1)[-1], self._idx),
                                  ua.Variant(value, vt))
        self._nodes[path] = (nodeid, vt)
        self._values[path] = value

    # ---- commands ----
    def _method(self, cmd: Command) -> Callable[[ua.NodeId], Awaitable[Any]]:
        async def call(parent: ua.NodeId) -> Any:
            return await self._run(cmd)

        return call

    async def _select_profile(self, parent: ua.NodeId, name: ua.Variant) -> Any:
        if not isinstance(name.Value, str):
            return ua.StatusCode(ua.StatusCodes.BadInvalidArgument)
        return await self._run(Command.select_profile(name.Value))

    async def _run(self, cmd: Command) -> Any:
        label = cmd.kind.name if cmd.profile is None else f"{cmd.kind.name} {cmd.profile}"
        try:
            res = await asyncio.wait_for(self.on_command(cmd), self.config.command_timeout_s)
        except TimeoutError:
            await self._set("Supervisor.LastCommand", label)
            await self._set("Supervisor.LastResult", "timeout: no scan")
            return ua.StatusCode(ua.StatusCodes.BadTimeout)
        await self._set("Supervisor.LastCommand", label)
        await self._set("Supervisor.LastResult",
                        ("accepted: " if res.accepted else "refused: ") + res.reason)
        if not res.accepted:
            return ua.StatusCode(ua.StatusCodes.BadInvalidState)
        return [ua.Variant(res.reason, VT.String)]

    # ---- publishing ----
    async def _set(self, path: str, value: object) -> None:
        if self._server is None or self._values.get(path, _UNSET) == value:
            return
        if isinstance(value, float) and math.isnan(value) and _isnan(self._values.get(path)):
            return
        nodeid, vt = self._nodes[path]
        self._values[path] = value
        await self._server.write_attribute_value(nodeid, ua.DataValue(ua.Variant(value, vt)))

    async def publish(self, out: SupervisorOutputs, inputs: SupervisorInputs | None = None,
                      telemetry: Telemetry | None = None) -> None:
        """Write the tags of this scan (:func:`supervisor.opcua_tags.tag_values`)."""
        await self.write_tags(tag_values(out, inputs, telemetry, canopen=bool(self._canopen)))

    async def write_tags(self, values: Mapping[str, object]) -> None:
        """Write ``values`` (node path -> value); unknown paths raise KeyError."""
        for path, value in values.items():
            await self._set(path, value)


_UNSET = object()


def _isnan(v: object) -> bool:
    return isinstance(v, float) and math.isnan(v)
