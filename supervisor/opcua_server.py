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

Unknown values are NaN. ``publish`` writes only values that changed. The
server does not step the state machine: a method call hands its ``Command``
to ``on_command`` (the scan loop, which applies it at its next scan) and
returns that scan's result.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import hashlib
import hmac
import ipaddress
import logging
import math
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass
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
from supervisor.state_machine import Command, CommandResult, SupervisorOutputs
from supervisor.telemetry import Telemetry

log = logging.getLogger(__name__)

NAMESPACE_URI = "urn:twinrig:supervisor"
NAN = math.nan


# ---------------------------------------------------------------------------- config


@dataclass(frozen=True)
class OpcUser:
    """An operator allowed to call commands: name and the SHA-256 hex digest of the password."""

    name: str
    password_sha256: str

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("OpcUser.name must not be empty")
        digest = self.password_sha256.lower()
        if len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
            raise ValueError(f"OpcUser.password_sha256 of {self.name!r} must be 64 hex digits")

    @classmethod
    def with_password(cls, name: str, password: str) -> OpcUser:
        return cls(name, hashlib.sha256(password.encode()).hexdigest())

    def check(self, password: str) -> bool:
        digest = hashlib.sha256(password.encode()).hexdigest()
        return hmac.compare_digest(digest, self.password_sha256.lower())


#: The security policies the server can offer, by their config names.
POLICIES: Mapping[str, ua.SecurityPolicyType] = {
    "None": ua.SecurityPolicyType.NoSecurity,
    "Basic256Sha256_Sign": ua.SecurityPolicyType.Basic256Sha256_Sign,
    "Basic256Sha256_SignAndEncrypt": ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt,
}
APPLICATION_URI = "urn:twinrig:supervisor"
#: File names of the server's own certificate and key when generated into ``pki_dir``.
GENERATED_CERT, GENERATED_KEY = "server_cert.der", "server_key.pem"


def is_loopback(host: str) -> bool:
    """``127.0.0.0/8``, ``::1`` or ``localhost``: reachable from this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name other than localhost: may resolve anywhere
        return False


@dataclass(frozen=True)
class OpcUaConfig:
    host: str = "127.0.0.1"
    port: int = 4840
    users: tuple[OpcUser, ...] = ()
    anonymous_read: bool = True
    command_timeout_s: float = 2.0  # a method call waits this long for its scan
    security: tuple[str, ...] = ("None",)
    """Offered policies, names of :data:`POLICIES`. The Basic256Sha256 ones need the
    server's certificate (``certificate`` + ``private_key``, or generated into
    ``pki_dir``) and ``trusted_clients``."""
    certificate: str = ""
    private_key: str = ""
    pki_dir: str = ""
    """Where the server's certificate and key are generated on first start (and kept:
    clients pin it), when ``certificate`` is not given."""
    trusted_clients: str = ""
    """A folder of trusted client certificates (.der / .pem); default ``<pki_dir>/trusted``.
    A secure channel from a certificate not in it is refused."""
    allow_none_remote: bool = False
    """Offer SecurityPolicy None on a host other than loopback (explicitly, or never)."""

    def __post_init__(self) -> None:
        if self.__dict__.get("_unchecked"):
            return
        problems = self.problems()
        if problems:
            raise ValueError("; ".join(problems))

    def problems(self) -> list[str]:
        """Every mistake of the settings, one line each."""
        out: list[str] = []
        if not isinstance(self.host, str) or not self.host:
            out.append("host must be a non-empty string")
        if isinstance(self.port, bool) or not (isinstance(self.port, int)
                                               and 1 <= self.port <= 65535):
            out.append(f"port must be an int in 1..65535, got {self.port!r}")
        if not (isinstance(self.command_timeout_s, (int, float))
                and self.command_timeout_s > 0.0):
            out.append(f"command_timeout_s must be > 0, got {self.command_timeout_s!r}")
        names = [u.name for u in self.users]
        if len(set(names)) != len(names):
            out.append(f"users has duplicate names: {names!r}")
        for key in ("anonymous_read", "allow_none_remote"):
            if not isinstance(getattr(self, key), bool):
                out.append(f"{key} must be true or false, got {getattr(self, key)!r}")
        bad = [p for p in self.security if p not in POLICIES]
        if bad or not self.security:
            out.append(f"security must list one or more of {', '.join(POLICIES)}, "
                       f"got {list(self.security)!r}")
        if self.secure:
            if bool(self.certificate) != bool(self.private_key):
                out.append("certificate and private_key go together (or neither: generated "
                           "into pki_dir)")
            if not self.certificate and not self.pki_dir:
                out.append(f"security {self.secure_names()!r} needs the server's certificate: "
                           "certificate + private_key, or pki_dir to generate it into")
            if not self.trusted_folder:
                out.append(f"security {self.secure_names()!r} needs trusted_clients (a folder "
                           "of client certificates) or pki_dir (then <pki_dir>/trusted)")
        if ("None" in self.security and isinstance(self.host, str) and self.host
                and not is_loopback(self.host) and self.allow_none_remote is not True):
            out.append(f"security \"None\" on host {self.host!r} (not loopback): anyone on "
                       "that network reads the traffic and the passwords; offer "
                       "Basic256Sha256_SignAndEncrypt, or set allow_none_remote = true")
        return out

    @property
    def secure(self) -> bool:
        return any(p != "None" for p in self.security)

    def secure_names(self) -> list[str]:
        return [p for p in self.security if p != "None"]

    @property
    def trusted_folder(self) -> str:
        if self.trusted_clients:
            return self.trusted_clients
        return str(Path(self.pki_dir) / "trusted") if self.pki_dir else ""

    @property
    def endpoint(self) -> str:
        return f"opc.tcp://{self.host}:{self.port}"

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], base: Path | None = None) -> OpcUaConfig:
        """From a TOML table: host, port, anonymous_read, command_timeout_s, security,
        certificate, private_key, pki_dir, trusted_clients (paths relative to ``base``,
        the config file's folder), allow_none_remote and ``[[users]]`` with ``name``
        and ``password_sha256`` (or ``password``). Every mistake, one line each, in
        one ValueError."""
        errs: list[str] = []
        known = {"host", "port", "anonymous_read", "command_timeout_s", "users", "security",
                 "certificate", "private_key", "pki_dir", "trusted_clients",
                 "allow_none_remote"}
        unknown = set(table) - known
        if unknown:
            errs.append(f"unknown OPC UA config keys: {sorted(unknown)} "
                        f"(valid: {', '.join(sorted(known))})")
        users = []
        raw_users = table.get("users", ())
        if not isinstance(raw_users, (list, tuple)):
            errs.append("users must be a list of tables ([[supervisor.opcua.users]])")
            raw_users = ()
        for u in raw_users:
            if not isinstance(u, Mapping):
                errs.append(f"an OPC UA user must be a table, got {u!r}")
                continue
            extra = set(u) - {"name", "password_sha256", "password"}
            if extra:
                errs.append(f"unknown OPC UA user keys: {sorted(extra)}")
                continue
            if ("password" in u) == ("password_sha256" in u):
                errs.append(f"OPC UA user {u.get('name')!r} needs exactly one of "
                            "password_sha256 or password")
                continue
            try:
                if "password" in u:
                    users.append(OpcUser.with_password(str(u.get("name", "")),
                                                       str(u["password"])))
                else:
                    users.append(OpcUser(str(u.get("name", "")), str(u["password_sha256"])))
            except ValueError as exc:
                errs.append(str(exc))
        kw: dict[str, Any] = {k: table[k] for k in ("host", "port", "anonymous_read",
                                                    "command_timeout_s", "allow_none_remote")
                              if k in table}
        if "security" in table:
            sec = table["security"]
            sec = [sec] if isinstance(sec, str) else sec
            if not (isinstance(sec, list) and all(isinstance(x, str) for x in sec)):
                errs.append(f"security must be a list of policy names, got {sec!r}")
            else:
                kw["security"] = tuple(sec)
        for key in ("certificate", "private_key", "pki_dir", "trusted_clients"):
            if key in table:
                v = table[key]
                if not isinstance(v, str) or not v:
                    errs.append(f"{key} must be a path, got {v!r}")
                    continue
                kw[key] = str((base or Path.cwd()) / v) if not Path(v).is_absolute() else v
        # every field's checks (the dataclass's own raise would say only the first)
        errs += _defaults_with(users=tuple(users), **kw).problems()
        for path_key in ("certificate", "private_key"):
            path = kw.get(path_key)
            if path and not Path(path).is_file():
                errs.append(f"{path_key} {path!r}: no such file")
        if errs:
            raise ValueError("\n".join(errs))
        return cls(users=tuple(users), **kw)


def _defaults_with(**values: Any) -> OpcUaConfig:
    """An unchecked :class:`OpcUaConfig` of ``values`` (for :meth:`OpcUaConfig.problems`)."""
    probe = object.__new__(OpcUaConfig)
    object.__setattr__(probe, "_unchecked", True)
    for f in dataclasses.fields(OpcUaConfig):
        object.__setattr__(probe, f.name, values.get(f.name, f.default))
    return probe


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
        s = self._set
        await s("Supervisor.State", int(out.state))
        await s("Supervisor.StateName", out.state.name)
        await s("Supervisor.Phase", out.phase)
        await s("Supervisor.Profile", out.profile or "")
        await s("Supervisor.ProfileTime_s", NAN if out.profile_t_s is None else out.profile_t_s)
        await s("Supervisor.ScanCount", out.scan_cnt)
        latched = {a.name: a for a in out.alarms}
        await s("Alarms.Active", [a.name for a in out.alarms])
        for name in ALARM_NAMES:
            a = latched.get(name)
            await s(f"Alarms.{name}.Latched", a is not None)
            await s(f"Alarms.{name}.TripTime_s", NAN if a is None else a.t_s)
        do = out.do
        for ax, (motor, unload, amp) in ((1, (do.motor_contactor_ax1, do.unload_valve_ax1,
                                              do.amp_enable_ax1)),
                                         (2, (do.motor_contactor_ax2, do.unload_valve_ax2,
                                              do.amp_enable_ax2))):
            await s(f"Axis{ax}.MotorContactor", motor)
            await s(f"Axis{ax}.UnloadValveClosed", unload)
            await s(f"Axis{ax}.AmpEnable", amp)
        if inputs is not None:
            di = inputs.di
            await s("Supervisor.EStopPressed", di.estop_pressed)
            for ax, bits in ((1, (di.pump_running_ax1, di.pressure_ok_ax1, di.limit_min_ax1,
                                  di.limit_max_ax1, di.amp_enabled_ax1)),
                             (2, (di.pump_running_ax2, di.pressure_ok_ax2, di.limit_min_ax2,
                                  di.limit_max_ax2, di.amp_enabled_ax2))):
                for name, bit in zip(("PumpRunning", "PressureOk", "LimitMin", "LimitMax",
                                      "AmpEnabled"), bits, strict=True):
                    await s(f"Axis{ax}.{name}", bit)
            await s("Timing.HeartbeatAgeEmulator_s", _finite_or_nan(inputs.hb_age_emulator_s))
            await s("Timing.HeartbeatAgeController_s", _finite_or_nan(inputs.hb_age_controller_s))
        if telemetry is not None:
            for ax, t in ((1, telemetry.axis1), (2, telemetry.axis2)):
                await s(f"Axis{ax}.Position_m", t.pos_m)
                await s(f"Axis{ax}.SupplyPressure_Pa", t.supply_pa)
                await s(f"Axis{ax}.ChamberA_Pa", t.p1_pa)
                await s(f"Axis{ax}.ChamberB_Pa", t.p2_pa)
                await s(f"Axis{ax}.DeadZone", list(t.deadzone))
            await s("Sync.Error_m", telemetry.sync_error_m)
            tm = telemetry.timing
            await s("Timing.ScanPeriod_s", tm.scan_period_s)
            await s("Timing.ScanLatenessP50_s", tm.scan_lateness_p50_s)
            await s("Timing.ScanLatenessP99_s", tm.scan_lateness_p99_s)
            await s("Timing.ScanLatenessMax_s", tm.scan_lateness_max_s)
            await s("Timing.MissedScans", tm.missed_scans)
            if self._canopen and telemetry.canopen:
                await s("CANopen.Syncs", telemetry.canopen_syncs)
                for n in telemetry.canopen:
                    await s(f"CANopen.{n.role}.NmtState", n.nmt_state)
                    await s(f"CANopen.{n.role}.HeartbeatAge_s", n.heartbeat_age_s)
                    await s(f"CANopen.{n.role}.BootUps", n.boot_ups)
                    await s(f"CANopen.{n.role}.EmcyCount", n.emcy_count)
                    await s(f"CANopen.{n.role}.LastEmcy", n.last_emcy)


_UNSET = object()


def _isnan(v: object) -> bool:
    return isinstance(v, float) and math.isnan(v)


def _finite_or_nan(v: float) -> float:
    return v if math.isfinite(v) else NAN
