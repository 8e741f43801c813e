"""docker-compose.yml and the Dockerfile, checked statically (no Docker engine here).

PyYAML is not a dependency, so the compose file keeps to a strict subset that
:func:`read_compose` parses: block mappings by indentation, scalars (plain or
JSON double-quoted), JSON flow lists, comments. Anything else fails the test.
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path
from typing import Any

import pytest

from runtime.config import load_config
from twinrig.cli import build_parser

pytestmark = pytest.mark.timeout(30)
ROOT = Path(__file__).resolve().parents[2]
_KEY = re.compile(r"^([A-Za-z_][A-Za-z0-9_.-]*):(?: (.*))?$")


def _scalar(text: str, where: str) -> Any:
    if text.startswith(("[", '"')):
        return json.loads(text)
    if text[:1] in "&*!|>{'" or text.startswith("- "):
        raise ValueError(f"{where}: outside the strict subset: {text!r}")
    return text


def read_compose(path: Path) -> dict[str, Any]:
    root: dict[str, Any] = {}
    stack: list[tuple[int, dict[str, Any]]] = [(-1, root)]
    for n, raw in enumerate(path.read_text().splitlines(), 1):
        where = f"{path.name}:{n}"
        if "\t" in raw:
            raise ValueError(f"{where}: tab")
        line = raw.split(" #", 1)[0].rstrip() if not raw.lstrip().startswith("#") else ""
        if not line.strip():
            continue
        indent = len(line) - len(line.lstrip(" "))
        m = _KEY.match(line.strip())
        if m is None:
            raise ValueError(f"{where}: not 'key: value': {line!r}")
        while indent <= stack[-1][0]:
            stack.pop()
        parent = stack[-1][1]
        key, value = m.group(1), m.group(2)
        if key in parent:
            raise ValueError(f"{where}: duplicate key {key!r}")
        if value is None:
            parent[key] = {}
            stack.append((indent, parent[key]))
        else:
            parent[key] = _scalar(value, where)
    return root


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


def test_reader_rejects_what_it_does_not_understand(tmp_path: Path) -> None:
    for text in ("a:\n  b: &anchor 1\n", "a: |\n  text\n", "a:\n\tb: 1\n", "- x\n", "a: 1\na: 2\n"):
        path = tmp_path / "c.yml"
        path.write_text(text)
        with pytest.raises(ValueError):
            read_compose(path)
