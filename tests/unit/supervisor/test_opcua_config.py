"""OPC UA config and access rules without a server: users, TOML tables, roles per request."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from asyncua import ua
from asyncua.crypto.permission_rules import User, UserRole

from supervisor.opcua_server import OpcUaConfig, OpcUser, _OperatorRuleset, _UserManager


def test_defaults_bind_loopback_4840() -> None:
    c = OpcUaConfig()
    assert (c.host, c.port, c.endpoint) == ("127.0.0.1", 4840, "opc.tcp://127.0.0.1:4840")
    assert c.anonymous_read and c.users == ()


def test_user_password_check() -> None:
    u = OpcUser.with_password("op", "pw")
    assert u.password_sha256 == hashlib.sha256(b"pw").hexdigest()
    assert u.check("pw") and not u.check("pW") and not u.check("")
    assert OpcUser("op", u.password_sha256.upper()).check("pw")


def test_from_mapping() -> None:
    digest = hashlib.sha256(b"b").hexdigest()
    c = OpcUaConfig.from_mapping({
        "host": "127.0.0.1", "port": 4841, "anonymous_read": False,
        "users": [{"name": "a", "password": "a"}, {"name": "b", "password_sha256": digest}],
    })
    assert c.port == 4841 and not c.anonymous_read
    assert [u.name for u in c.users] == ["a", "b"] and c.users[1].check("b")


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"prot": 1}, "unknown OPC UA config keys"),
        ({"port": 0}, "port"),
        ({"port": "4840"}, "port"),
        ({"host": ""}, "host"),
        ({"users": [{"name": "a"}]}, "exactly one"),
        ({"users": [{"name": "a", "password": "x", "password_sha256": "0" * 64}]}, "exactly one"),
        ({"users": [{"name": "a", "password_sha256": "xyz"}]}, "64 hex"),
        ({"users": [{"name": "a", "password": "x", "role": "admin"}]}, "unknown OPC UA user"),
        ({"users": [{"name": "a", "password": "x"}, {"name": "a", "password": "y"}]}, "duplicate"),
    ],
)
def test_bad_config_is_rejected(table: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        OpcUaConfig.from_mapping(table)


def test_user_manager_roles() -> None:
    um = _UserManager(OpcUaConfig(users=(OpcUser.with_password("op", "pw"),)))
    anon = um.get_user(None, certificate=b"channel cert")
    assert anon is not None and anon.role is UserRole.Anonymous
    op = um.get_user(None, "op", "pw")
    assert op is not None and op.role is UserRole.User and op.name == "op"
    assert um.get_user(None, "op", "no") is None and um.get_user(None, "x", "pw") is None
    closed = _UserManager(OpcUaConfig(anonymous_read=False))
    assert closed.get_user(None) is None


def _req(name: str) -> ua.NodeId:
    return ua.NodeId(getattr(ua.ObjectIds, f"{name}Request_Encoding_DefaultBinary"))


@pytest.mark.parametrize(
    ("role", "request_name", "allowed"),
    [
        (UserRole.Anonymous, "Read", True),
        (UserRole.Anonymous, "Browse", True),
        (UserRole.Anonymous, "CreateSubscription", True),
        (UserRole.Anonymous, "Write", False),
        (UserRole.Anonymous, "Call", False),
        (UserRole.Anonymous, "AddNodes", False),
        (UserRole.User, "Write", True),  # reaches the tags' access level, which refuses
        (UserRole.User, "Call", True),
        (UserRole.User, "AddNodes", False),
        (UserRole.User, "DeleteNodes", False),
    ],
)
def test_ruleset(role: UserRole, request_name: str, allowed: bool) -> None:
    assert _OperatorRuleset().check_validity(User(role=role), _req(request_name), None) is allowed


@pytest.mark.parametrize(("host", "loopback"), [
    ("127.0.0.1", True), ("127.0.0.2", True), ("::1", True), ("localhost", True),
    ("0.0.0.0", False), ("192.168.1.10", False), ("rig-pc", False), ("::", False)])
def test_none_is_refused_off_loopback_unless_allowed(host: str, loopback: bool) -> None:
    if loopback:
        assert OpcUaConfig.from_mapping({"host": host}).security == ("None",)
        return
    with pytest.raises(ValueError, match=r"not loopback.*allow_none_remote"):
        OpcUaConfig.from_mapping({"host": host})
    allowed = OpcUaConfig.from_mapping({"host": host, "allow_none_remote": True})
    assert allowed.security == ("None",) and allowed.host == host


def test_secure_policies_need_a_certificate_and_trusted_clients(tmp_path: Path) -> None:
    with pytest.raises(ValueError) as exc:
        OpcUaConfig.from_mapping({"host": "0.0.0.0",
                                  "security": ["Basic256Sha256_SignAndEncrypt"]})
    lines = str(exc.value).splitlines()
    assert len(lines) == 2 and "certificate" in lines[0] and "trusted_clients" in lines[1]
    ok = OpcUaConfig.from_mapping({"host": "0.0.0.0", "pki_dir": "pki",
                                   "security": ["Basic256Sha256_SignAndEncrypt",
                                                "Basic256Sha256_Sign"]}, base=tmp_path)
    assert ok.secure and ok.pki_dir == str(tmp_path / "pki")  # relative to the file
    assert ok.trusted_folder == str(tmp_path / "pki" / "trusted")
    with pytest.raises(ValueError, match="go together"):
        OpcUaConfig.from_mapping({"security": ["Basic256Sha256_Sign"], "pki_dir": "p",
                                  "certificate": str(tmp_path / "c.der")})


def test_every_mistake_of_the_table_at_once(tmp_path: Path) -> None:
    with pytest.raises(ValueError) as exc:
        OpcUaConfig.from_mapping({"prot": 1, "port": 0, "security": ["Basic128"],
                                  "certificate": str(tmp_path / "nope.der"),
                                  "private_key": str(tmp_path / "nope.pem")})
    text = str(exc.value)
    for word in ("unknown OPC UA config keys", "port", "security must list",
                 "certificate", "private_key"):
        assert word in text, (word, text)
    assert len(text.splitlines()) >= 5
