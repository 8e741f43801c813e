"""docker-compose.yml and the Dockerfile, checked statically (no Docker engine here).

The compose file is read as compose reads it, with a YAML library, and
validated against the Compose Specification's JSON schema (vendored from
the compose-spec project in ``compose_spec/``, Apache-2.0, its LICENSE
beside it); then each service's command is checked against the CLI.
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import yaml

from runtime.config import load_config
from twinrig.cli import build_parser

pytestmark = pytest.mark.timeout(30)
ROOT = Path(__file__).resolve().parents[2]
SCHEMA = Path(__file__).parent / "compose_spec" / "compose-spec.json"


def compose_errors(doc: Any) -> list[str]:
    """Every way ``doc`` breaks the Compose Specification, one line each."""
    schema = json.loads(SCHEMA.read_text())
    validator = jsonschema.Draft7Validator(schema)
    return sorted(f"{'/'.join(str(p) for p in e.absolute_path) or '<root>'}: {e.message}"
                  for e in validator.iter_errors(doc))


def read_compose(path: Path) -> dict[str, Any]:
    doc = yaml.safe_load(path.read_text())
    errors = compose_errors(doc)
    if errors:
        raise ValueError(f"{path.name} is not a valid compose file: " + "; ".join(errors))
    assert isinstance(doc, dict)
    return doc


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    return read_compose(ROOT / "docker-compose.yml")


def test_services_and_router(compose: dict[str, Any]) -> None:
    services = compose["services"]
    assert {"zenohd", "emulator", "controller"} <= set(services)
    assert services["zenohd"]["image"].startswith("eclipse/zenoh:")
    router = services["zenohd"]["command"]
    assert "--no-multicast-scouting" in router and "tcp/0.0.0.0:7447" in router
    for svc in services.values():  # published on loopback only
        assert all(p.startswith("127.0.0.1:") for p in svc.get("ports", []))
    assert ("supervisor" in services) == ("supervisor" in build_parser().format_help())


def test_each_twinrig_command_is_a_valid_invocation(compose: dict[str, Any]) -> None:
    parser = build_parser()
    checked = 0
    for name, svc in compose["services"].items():
        cmd = svc.get("command")
        if name == "zenohd":
            continue
        assert isinstance(cmd, list) and cmd[0] == "twinrig", name
        args = parser.parse_args(cmd[1:])  # SystemExit(2) on a bad option
        assert args.command == name
        if args.config:  # the config the container sees is the repo's config/
            path = ROOT / Path(args.config).relative_to("/app")
            if name == "supervisor":
                from supervisor.process.config import load_process_config

                transport = load_process_config(path).transport
            else:
                cfg = load_config(path)
                transport = getattr(cfg, name).transport
                if name == "controller":
                    assert len(cfg.controller.theta1) == 8 and len(cfg.controller.theta2) == 8
                    assert cfg.controller.start == "supervisor"
            assert transport.startswith("zenoh:twinrig?mode=client&connect=tcp/zenohd:")
        checked += 1
    assert checked >= 3


def test_dockerfile_builds_what_the_compose_file_runs() -> None:
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11", text, re.M)
    find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"]["find"]
    for folder in {p.rstrip("*") for p in find["include"]} | {"config"}:  # every package
        assert re.search(rf"^COPY {folder} ", text, re.M), folder
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    copied = " ".join(re.findall(r"^COPY (.*) \./$", text, re.M))
    for needed in (project["readme"], *project.get("license-files", [])):  # the build reads them
        assert needed in copied.split(), needed
    assert "pip install" in text and "USER " in text
    cmd = re.search(r"^CMD (.*)$", text, re.M)
    assert cmd is not None and json.loads(cmd.group(1))[0] == "twinrig"


@pytest.mark.parametrize(("text", "why"), [
    ("services:\n  a:\n    image: x\n    comand: [\"twinrig\"]\n", "comand"),
    ("services:\n  a:\n    image: x\n    ports: {a: 1}\n", "ports"),
    ("services:\n  a:\n    image: x\n    stop_grace_period: [1]\n", "stop_grace_period"),
    ("servics: {}\n", "servics"),
])
def test_the_schema_catches_what_compose_would_refuse(tmp_path: Path, text: str,
                                                      why: str) -> None:
    path = tmp_path / "docker-compose.yml"
    path.write_text(text)
    with pytest.raises(ValueError, match=why):
        read_compose(path)


def test_anchors_and_block_strings_are_fine_yaml(tmp_path: Path) -> None:
    path = tmp_path / "docker-compose.yml"
    path.write_text("x-common: &common\n  image: twinrig:latest\nservices:\n"
                    "  emulator:\n    <<: *common\n    command: >\n      twinrig emulator\n")
    doc = read_compose(path)
    assert doc["services"]["emulator"] == {"image": "twinrig:latest",
                                           "command": "twinrig emulator\n"}
