"""The import rules of the source packages, checked on the parsed source (nothing is imported).

Four rules, each one test function below, declared as data in the tables that follow:

1. layers: a package imports only packages of strictly lower layers, plus itself;
2. process purity: in each process package the process lives in ``<pkg>/process/``; the other
   modules of the package are pure and do not import it, and ``<pkg>/process/core.py`` imports
   neither the bus side, nor the driver, nor the clock;
3. no import circles between files (every import, function-level ones included, except those
   under ``if TYPE_CHECKING:``; a submodule's implied import of its parent packages does not count);
4. an import inside a function or method carries a comment (same line, or the line above) saying
   why it is not at the module top.

"Ours" is the top-level names in ``LAYERS``; every other import (stdlib, numpy, can, zenoh...) is
ignored. A package that does not exist yet is absent from the graph. The checker is a set of
functions taking a root path, so the synthetic trees of the self-tests at the bottom go through the
same code as the real tree. The real tree is the repo root (``parents[2]`` of this file, which lives
in ``tests/unit/``), or ``$TWINRIG_IMPORT_RULES_ROOT`` if that is set.
"""

from __future__ import annotations

import ast
import io
import os
import textwrap
import tokenize
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import pytest

# --------------------------------------------------------------------------------------------
# The rules, as data. Edit here.
# --------------------------------------------------------------------------------------------

#: (layer, top-level packages, what lives there). A package may import only packages of strictly
#: lower layers, plus itself: packages sharing a layer never import each other.
LAYERS: tuple[tuple[int, tuple[str, ...], str], ...] = (
    (0, ("paper",), "the paper's constants: Table 1 models, the control period"),
    (1, ("bus",), "DBC, codec, transports"),
    (2, ("runtime",), "realtime pieces the three processes share: timerfd clock, GC watch, "
                      "stopwatch, scheduling priority, event log, process config"),
    (3, ("emulator", "controller", "supervisor"), "the three processes; never each other"),
    (4, ("twinrig",), "CLI, orchestration, experiments, reports, fault campaigns"),
    (5, ("bench",), "benchmarks: may import anything"),
)

#: Packages whose process lives in the subpackage ``<pkg>/<PROCESS_SUBPACKAGE>/``. Every other
#: module of such a package is pure: it must not import ``<pkg>.process`` or anything below it.
#: If ``<pkg>/process/`` does not exist, there is nothing to check for that package.
PROCESS_PACKAGES: tuple[str, ...] = ("emulator", "controller", "supervisor")
PROCESS_SUBPACKAGE = "process"

#: (module, modules it must not import, itself or anything below them); ``{pkg}`` stands for each
#: of ``PROCESS_PACKAGES``.
PROCESS_FORBIDDEN: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("{pkg}.process.core", ("{pkg}.process.bus_side", "{pkg}.process.driver", "runtime.clock")),
)

#: Do imports under ``if TYPE_CHECKING:`` count for rules 1 and 2? (They never count for the
#: circles of rule 3, nor for rule 4.)
TYPE_CHECKING_IMPORTS_COUNT_FOR_LAYERS = True

#: Folders never scanned, at any depth.
EXCLUDED_DIRS: frozenset[str] = frozenset({"tests", ".venv", "build", "__pycache__"})

ROOT_ENV = "TWINRIG_IMPORT_RULES_ROOT"
DEFAULT_ROOT = Path(__file__).resolve().parents[2]

LAYER_OF: dict[str, int] = {pkg: layer for layer, pkgs, _ in LAYERS for pkg in pkgs}


# --------------------------------------------------------------------------------------------
# The checker: scan a root into a Tree, then one function per rule, each -> a list of messages.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Target:
    """One module an import statement brings in (ours only)."""

    module: str  # absolute dotted name, e.g. "bus.codec"
    file: str | None  # its file relative to the root, or None if it is not in the tree
    names: tuple[str, ...]  # names taken from it by ``from m import ...`` ("" for plain import)
    aliases: tuple[str, ...]  # dotted names the import reaches: module, and module.name for each


@dataclass(frozen=True)
class Import:
    file: str  # importing file, relative to the root
    line: int
    end_line: int
    text: str  # the statement, shortened: "from bus.codec import Codec"
    targets: tuple[Target, ...]
    function: str | None  # qualified name of the enclosing function, if any
    type_checking: bool  # under ``if TYPE_CHECKING:``


@dataclass
class Tree:
    root: Path
    modules: dict[str, str] = field(default_factory=dict)  # dotted name -> file
    module_of: dict[str, str] = field(default_factory=dict)  # file -> dotted name
    imports: list[Import] = field(default_factory=list)
    lines: dict[str, list[str]] = field(default_factory=dict)  # file -> its source lines
    comment_lines: dict[str, set[int]] = field(default_factory=dict)  # file -> lines with a #
    problems: list[str] = field(default_factory=list)  # unreadable files, bad relative imports


def source_files(root: Path) -> list[Path]:
    """Every ``*.py`` under the top-level packages of ``LAYERS`` that exist under ``root``."""
    found: list[Path] = []
    for pkg in sorted(LAYER_OF):
        top = root / pkg
        if top.is_dir():
            for dirpath, dirnames, filenames in os.walk(top):
                dirnames[:] = sorted(d for d in dirnames if d not in EXCLUDED_DIRS)
                found += [Path(dirpath) / f for f in sorted(filenames) if f.endswith(".py")]
        elif (root / f"{pkg}.py").is_file():
            found.append(root / f"{pkg}.py")
    return found


def _module_name(rel: Path) -> str:
    parts = list(rel.with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    if isinstance(test, ast.Name):
        return test.id == "TYPE_CHECKING"
    return (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
            and isinstance(test.value, ast.Name) and test.value.id == "typing")


#: The fields of a statement that hold statements (an import is a statement, so only these are
#: walked; ``handlers`` and ``cases`` hold except handlers and match cases, which have a body).
_BLOCKS = ("body", "orelse", "finalbody", "handlers", "cases")


def _walk_imports(
    stmts: Sequence[ast.AST], function: str | None = None, scope: str = "",
    type_checking: bool = False,
) -> Iterator[tuple[ast.Import | ast.ImportFrom, str | None, bool]]:
    """(import node, enclosing function's qualified name or None, under TYPE_CHECKING)."""
    for node in stmts:
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node, function, type_checking
            continue
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            yield from _walk_imports(node.body, function, scope, True)
            yield from _walk_imports(node.orelse, function, scope, type_checking)
            continue
        inner_function, inner_scope = function, scope
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            inner_scope = f"{scope}.{node.name}" if scope else node.name
            if not isinstance(node, ast.ClassDef):
                inner_function = inner_scope
        for block in _BLOCKS:
            children = getattr(node, block, None)
            if children:
                yield from _walk_imports(children, inner_function, inner_scope, type_checking)


def _comment_lines(source: str) -> set[int]:
    lines: set[int] = set()
    try:
        for tok in tokenize.generate_tokens(io.StringIO(source).readline):
            if tok.type == tokenize.COMMENT:
                lines.add(tok.start[0])
    except (tokenize.TokenError, SyntaxError):
        pass
    return lines


def has_comment(tree: Tree, file: str, line: int) -> bool:
    """Whether ``line`` of ``file`` holds a comment (a ``#`` outside a string). Tokenizes a file
    only when one of the lines asked about has a ``#`` at all."""
    lines = tree.lines.get(file, [])
    if not 0 < line <= len(lines) or "#" not in lines[line - 1]:
        return False
    if file not in tree.comment_lines:
        tree.comment_lines[file] = _comment_lines("".join(lines))
    return line in tree.comment_lines[file]


def _target(tree: Tree, module: str, names: tuple[str, ...], submodule: bool = False) -> Target:
    """``aliases``: for ``from m import n`` where ``m.n`` is no module in the tree, ``m.n`` too
    (it may be a module that does not exist yet, or one that ``m/__init__.py`` re-exports)."""
    aliases = (module,) if submodule else (module, *(f"{module}.{n}" for n in names if n != "*"))
    return Target(module, tree.modules.get(module), names, aliases)


def _resolve(tree: Tree, rel: str, node: ast.Import | ast.ImportFrom) -> tuple[Target, ...] | str:
    """The targets of one statement that are ours, or a problem description."""
    if isinstance(node, ast.Import):
        return tuple(_target(tree, a.name, ()) for a in node.names
                     if a.name.split(".")[0] in LAYER_OF)
    base = node.module or ""
    if node.level:
        here = tree.module_of[rel].split(".")
        package = here if rel.endswith("__init__.py") else here[:-1]
        if node.level - 1 >= len(package):
            return "relative import beyond the top-level package"
        package = package[: len(package) - (node.level - 1)]
        base = ".".join([*package, *([base] if base else [])])
    if base.split(".")[0] not in LAYER_OF:
        return ()
    targets: list[Target] = []
    from_base: list[str] = []
    for alias in node.names:
        sub = f"{base}.{alias.name}"
        if alias.name != "*" and sub in tree.modules:
            targets.append(_target(tree, sub, (alias.name,), submodule=True))
        else:
            from_base.append(alias.name)
    if from_base:
        targets.insert(0, _target(tree, base, tuple(from_base)))
    return tuple(targets)


def _statement_text(node: ast.Import | ast.ImportFrom) -> str:
    names = ", ".join(a.name for a in node.names)
    if isinstance(node, ast.Import):
        return f"import {names}"
    return f"from {'.' * node.level}{node.module or ''} import {names}"


def scan(root: Path) -> Tree:
    """Parse every source file under ``root`` and resolve its imports of our packages."""
    tree = Tree(root)
    parsed: list[tuple[str, ast.Module]] = []
    for path in source_files(root):
        relpath = path.relative_to(root)
        name, rel = _module_name(relpath), relpath.as_posix()
        # a package's __init__ wins over a same-named module (as the import system has it)
        if name not in tree.modules or relpath.name == "__init__.py":
            tree.modules[name] = rel
        tree.module_of[rel] = name
        try:
            source = path.read_text(encoding="utf-8")
            parsed.append((rel, ast.parse(source, filename=rel)))
        except (OSError, SyntaxError, ValueError) as exc:
            line = getattr(exc, "lineno", None) or 0
            tree.problems.append(f"{rel}:{line}: cannot parse: {exc}")
            continue
        tree.lines[rel] = source.splitlines(keepends=True)
    for rel, module in parsed:
        for node, function, type_checking in _walk_imports(module.body):
            resolved = _resolve(tree, rel, node)
            if isinstance(resolved, str):
                tree.problems.append(f"{rel}:{node.lineno}: {_statement_text(node)}: {resolved}")
                resolved = ()
            tree.imports.append(Import(
                rel, node.lineno, node.end_lineno or node.lineno, _statement_text(node),
                resolved, function, type_checking,
            ))
    return tree


def _top(module: str) -> str:
    return module.split(".")[0]


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _tc(imp: Import) -> str:
    return " [TYPE_CHECKING]" if imp.type_checking else ""


def check_layers(tree: Tree) -> list[str]:
    """Rule 1: ``file:line: imports X (layer a -> layer b)``, each import going up or across."""
    out: list[str] = []
    for imp in tree.imports:
        if imp.type_checking and not TYPE_CHECKING_IMPORTS_COUNT_FOR_LAYERS:
            continue
        own = _top(tree.module_of[imp.file])
        for t in imp.targets:
            dst = _top(t.module)
            if dst != own and LAYER_OF[dst] >= LAYER_OF[own]:
                out.append(f"{imp.file}:{imp.line}: imports {t.module} (layer {LAYER_OF[own]} "
                           f"{own} -> layer {LAYER_OF[dst]} {dst}){_tc(imp)}")
    return sorted(set(out), key=_by_file_line)


def _forbidden_for(tree: Tree) -> list[tuple[str, str, str]]:
    """(importing-module prefix or exact module, forbidden prefix, why) for every process package
    that has its ``process/`` subpackage in the tree."""
    rules: list[tuple[str, str, str]] = []
    for pkg in PROCESS_PACKAGES:
        if not (tree.root / pkg / PROCESS_SUBPACKAGE).is_dir():
            continue
        proc = f"{pkg}.{PROCESS_SUBPACKAGE}"
        rules.append((f"!{proc}", proc, f"pure module of {pkg}"))
        for module, forbidden in PROCESS_FORBIDDEN:
            for f in forbidden:
                rules.append((module.format(pkg=pkg), f.format(pkg=pkg), module.format(pkg=pkg)))
    return rules


def check_process_purity(tree: Tree) -> list[str]:
    """Rule 2: pure modules do not import ``<pkg>.process``; ``process/core.py`` stays clean."""
    out: list[str] = []
    rules = _forbidden_for(tree)
    for imp in tree.imports:
        if imp.type_checking and not TYPE_CHECKING_IMPORTS_COUNT_FOR_LAYERS:
            continue
        here = tree.module_of[imp.file]
        for who, forbidden, why in rules:
            if who.startswith("!"):  # every module of the package except those under who[1:]
                proc = who[1:]
                applies = _top(here) == _top(proc) and not _under(here, proc)
            else:
                applies = here == who
            if not applies:
                continue
            for t in imp.targets:
                hit = next((a for a in t.aliases if _under(a, forbidden)), None)
                if hit:
                    out.append(f"{imp.file}:{imp.line}: imports {hit} ({why} -> {forbidden})"
                               f"{_tc(imp)}")
    return sorted(set(out), key=_by_file_line)


def import_edges(tree: Tree) -> dict[tuple[str, str], list[tuple[Import, Target]]]:
    """File-level edges for rule 3: every import except TYPE_CHECKING ones, to files in the tree.
    Implied parent-package imports (``a/__init__.py`` for ``import a.b``) are not edges."""
    edges: dict[tuple[str, str], list[tuple[Import, Target]]] = {}
    for imp in tree.imports:
        if imp.type_checking:
            continue
        for t in imp.targets:
            if t.file is not None:
                edges.setdefault((imp.file, t.file), []).append((imp, t))
    return edges


def _sccs(nodes: Sequence[str], succ: dict[str, list[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components, iteratively."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for start in nodes:
        if start in index:
            continue
        work: list[tuple[str, Iterator[str]]] = [(start, iter(succ.get(start, ())))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp: list[str] = []
                    while True:
                        x = stack.pop()
                        on_stack.discard(x)
                        comp.append(x)
                        if x == v:
                            break
                    out.append(sorted(comp))
            elif w not in index:
                index[w] = low[w] = counter
                counter += 1
                stack.append(w)
                on_stack.add(w)
                work.append((w, iter(succ.get(w, ()))))
            elif w in on_stack:
                low[v] = min(low[v], index[w])
    return out


def find_circles(tree: Tree) -> list[str]:
    """Rule 3: one block per circle (SCC of size > 1, or a file importing itself), one line per
    edge: ``src:line -> dst: statement``."""
    edges = import_edges(tree)
    succ: dict[str, list[str]] = {}
    for src, dst in sorted(edges):
        succ.setdefault(src, []).append(dst)
    blocks: list[str] = []
    for comp in _sccs(sorted(tree.module_of), succ):
        members = set(comp)
        if len(comp) == 1 and (comp[0], comp[0]) not in edges:
            continue
        lines = [f"circle of {len(comp)} file(s): {', '.join(comp)}"]
        inside = [(imp, t) for (src, dst), uses in edges.items()
                  if src in members and dst in members for imp, t in uses]
        for imp, t in sorted(inside, key=lambda u: (u[0].file, u[0].line, u[1].module)):
            where = f" [in {imp.function}()]" if imp.function else ""
            names = ", ".join(t.names) if t.names else f"import {t.module}"
            lines.append(f"  {imp.file}:{imp.line} -> {t.file}: {names}{where}")
        blocks.append("\n".join(lines))
    return blocks


def check_function_imports(tree: Tree) -> list[str]:
    """Rule 4: an import inside a function (not under TYPE_CHECKING) needs a comment on one of its
    own lines or on the line directly above; a block of imports on consecutive lines of one
    function shares the comment above its first."""
    out: list[str] = []
    block_end: dict[tuple[str, str], tuple[int, bool]] = {}  # (file, function) -> (end, covered)
    for imp in sorted(tree.imports, key=lambda i: (i.file, i.line)):
        if imp.function is None or imp.type_checking:
            continue
        key = (imp.file, imp.function)
        covered = any(has_comment(tree, imp.file, n) for n in range(imp.line - 1, imp.end_line + 1))
        prev = block_end.get(key)
        if not covered and prev is not None and prev[0] == imp.line - 1:
            covered = prev[1]  # the same block as the import above
        block_end[key] = (imp.end_line, covered)
        if not covered:
            out.append(f"{imp.file}:{imp.line}: {imp.text} (in {imp.function}())")
    return sorted(out, key=_by_file_line)


def _by_file_line(msg: str) -> tuple[str, int, str]:
    file, line, rest = msg.split(":", 2)
    return file, int(line) if line.isdigit() else 0, rest


def _report(title: str, found: list[str]) -> str:
    return f"{len(found)} {title}:\n" + "\n".join(found)


# --------------------------------------------------------------------------------------------
# The rules on the real tree.
# --------------------------------------------------------------------------------------------


@cache
def _real_tree() -> Tree:
    root = Path(os.environ.get(ROOT_ENV) or DEFAULT_ROOT).resolve()
    return scan(root)


def test_sources_found_and_parsed() -> None:
    tree = _real_tree()
    assert tree.module_of, f"no source packages ({', '.join(sorted(LAYER_OF))}) under {tree.root}"
    if tree.problems:
        pytest.fail(_report("source problems", tree.problems), pytrace=False)


def test_rule1_layers() -> None:
    found = check_layers(_real_tree())
    if found:
        pytest.fail(_report("imports against the layers", found), pytrace=False)


def test_rule2_process_purity() -> None:
    found = check_process_purity(_real_tree())
    if found:
        pytest.fail(_report("imports against process purity", found), pytrace=False)


def test_rule3_no_import_circles() -> None:
    found = find_circles(_real_tree())
    if found:
        pytest.fail(_report("import circles", found), pytrace=False)


def test_rule4_function_level_imports_say_why() -> None:
    found = check_function_imports(_real_tree())
    if found:
        pytest.fail(_report("function-level imports without a comment", found), pytrace=False)


# --------------------------------------------------------------------------------------------
# The checker on tiny synthetic trees.
# --------------------------------------------------------------------------------------------


def _make(root: Path, files: dict[str, str]) -> Tree:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text), encoding="utf-8")
    return scan(root)


def test_checker_layer_violation(tmp_path: Path) -> None:
    tree = _make(tmp_path, {
        "paper/__init__.py": "",
        "bus/__init__.py": "",
        "bus/codec.py": "import numpy\nimport paper\nfrom emulator.rig import Rig\n",
        "emulator/__init__.py": "",
        "emulator/rig.py": "import bus.codec\nfrom controller import law\n",
        "controller/__init__.py": "",
        "controller/law.py": "import emulator.rig  # across layer 3\n",
        "bench/__init__.py": "import twinrig.cli\nimport emulator\n",
    })
    assert check_layers(tree) == [
        "bus/codec.py:3: imports emulator.rig (layer 1 bus -> layer 3 emulator)",
        "controller/law.py:1: imports emulator.rig (layer 3 controller -> layer 3 emulator)",
        "emulator/rig.py:2: imports controller.law (layer 3 emulator -> layer 3 controller)",
    ]


def test_checker_layer_violation_in_function_and_type_checking(tmp_path: Path) -> None:
    tree = _make(tmp_path, {
        "bus/__init__.py": "",
        "bus/x.py": """\
            from typing import TYPE_CHECKING
            if TYPE_CHECKING:
                from twinrig import cli
            def f():
                from supervisor import y  # lazy
        """,
    })
    assert check_layers(tree) == [
        "bus/x.py:3: imports twinrig (layer 1 bus -> layer 4 twinrig) [TYPE_CHECKING]",
        "bus/x.py:5: imports supervisor (layer 1 bus -> layer 3 supervisor)",
    ]


def test_checker_circle(tmp_path: Path) -> None:
    tree = _make(tmp_path, {
        "bus/__init__.py": "",
        "bus/a.py": "from bus.b import B\n",
        "bus/b.py": "import bus.a\n",
        "bus/c.py": "from bus.a import A\n",
    })
    assert find_circles(tree) == [
        "circle of 2 file(s): bus/a.py, bus/b.py\n"
        "  bus/a.py:1 -> bus/b.py: B\n"
        "  bus/b.py:1 -> bus/a.py: import bus.a"
    ]


def test_checker_circle_hidden_in_function(tmp_path: Path) -> None:
    tree = _make(tmp_path, {
        "emulator/__init__.py": "",
        "emulator/a.py": "import emulator.b\n",
        "emulator/b.py": "class K:\n    def m(self):\n        from emulator.a import x  # late\n",
    })
    assert find_circles(tree) == [
        "circle of 2 file(s): emulator/a.py, emulator/b.py\n"
        "  emulator/a.py:1 -> emulator/b.py: import emulator.b\n"
        "  emulator/b.py:3 -> emulator/a.py: x [in K.m()]"
    ]


def test_checker_type_checking_is_not_a_circle(tmp_path: Path) -> None:
    tree = _make(tmp_path, {
        "bus/__init__.py": "",
        "bus/a.py": "import bus.b\n",
        "bus/b.py": """\
            import typing
            from typing import TYPE_CHECKING
            if TYPE_CHECKING:
                from bus.a import A
            else:
                import numpy
            if typing.TYPE_CHECKING:
                import bus.a
            def f() -> None:
                if TYPE_CHECKING:
                    from bus import a
        """,
    })
    assert find_circles(tree) == []
    assert check_function_imports(tree) == []  # a TYPE_CHECKING import needs no comment


def test_checker_self_import_is_a_circle(tmp_path: Path) -> None:
    tree = _make(tmp_path, {"bus/__init__.py": "from bus import VERSION\nVERSION = 1\n"})
    assert find_circles(tree) == [
        "circle of 1 file(s): bus/__init__.py\n  bus/__init__.py:1 -> bus/__init__.py: VERSION"
    ]


def test_checker_implied_parent_packages_are_not_edges(tmp_path: Path) -> None:
    files = {
        "twinrig/__init__.py": "from twinrig.runtime import clock\n",
        "twinrig/runtime/__init__.py": "from twinrig.runtime.clock import Clock\n",
        "twinrig/runtime/clock.py": "import twinrig.runtime.config\nfrom twinrig import util\n",
        "twinrig/runtime/config.py": "",
        "twinrig/util.py": "",
    }
    assert find_circles(_make(tmp_path / "ok", files)) == []
    # an explicit import of a name from the package's __init__ is an edge, and here a circle
    files["twinrig/runtime/config.py"] = "from twinrig.runtime import Clock\n"
    assert find_circles(_make(tmp_path / "circle", files)) == [
        "circle of 3 file(s): twinrig/runtime/__init__.py, twinrig/runtime/clock.py, "
        "twinrig/runtime/config.py\n"
        "  twinrig/runtime/__init__.py:1 -> twinrig/runtime/clock.py: Clock\n"
        "  twinrig/runtime/clock.py:1 -> twinrig/runtime/config.py: import twinrig.runtime.config\n"
        "  twinrig/runtime/config.py:1 -> twinrig/runtime/__init__.py: Clock"
    ]


def test_checker_relative_imports_resolved(tmp_path: Path) -> None:
    tree = _make(tmp_path, {
        "bus/__init__.py": "from . import codec\nfrom .transport import open_bus\n",
        "bus/codec.py": "",
        "bus/transport.py": "from .codec import Codec\nfrom . import VERSION\n",
        "bus/sub/__init__.py": "from .. import codec\n",
        "bus/sub/deep.py": "from ..codec import Codec\nfrom ...emulator import rig\n",
        "emulator/__init__.py": "",
        "emulator/process/__init__.py": "",
        "emulator/process/core.py": "from . import bus_side\nfrom .. import rig\n",
        "emulator/process/bus_side.py": "",
        "emulator/rig.py": "from .process.core import step\n",
    })
    got = {(i.file, i.line): [t.module for t in i.targets] for i in tree.imports}
    assert got == {
        ("bus/__init__.py", 1): ["bus.codec"],
        ("bus/__init__.py", 2): ["bus.transport"],
        ("bus/transport.py", 1): ["bus.codec"],
        ("bus/transport.py", 2): ["bus"],
        ("bus/sub/__init__.py", 1): ["bus.codec"],
        ("bus/sub/deep.py", 1): ["bus.codec"],
        ("bus/sub/deep.py", 2): [],
        ("emulator/process/core.py", 1): ["emulator.process.bus_side"],
        ("emulator/process/core.py", 2): ["emulator.rig"],
        ("emulator/rig.py", 1): ["emulator.process.core"],
    }
    assert tree.problems == [
        "bus/sub/deep.py:2: from ...emulator import rig: "
        "relative import beyond the top-level package"
    ]
    assert find_circles(tree) == [
        "circle of 2 file(s): bus/__init__.py, bus/transport.py\n"
        "  bus/__init__.py:2 -> bus/transport.py: open_bus\n"
        "  bus/transport.py:2 -> bus/__init__.py: VERSION",
        "circle of 2 file(s): emulator/process/core.py, emulator/rig.py\n"
        "  emulator/process/core.py:2 -> emulator/rig.py: rig\n"
        "  emulator/rig.py:1 -> emulator/process/core.py: step",
    ]
    assert check_process_purity(tree) == [
        "emulator/process/core.py:1: imports emulator.process.bus_side "
        "(emulator.process.core -> emulator.process.bus_side)",
        "emulator/rig.py:1: imports emulator.process.core "
        "(pure module of emulator -> emulator.process)",
    ]


def test_checker_process_purity(tmp_path: Path) -> None:
    tree = _make(tmp_path, {
        "runtime/__init__.py": "",
        "runtime/clock.py": "",
        "controller/__init__.py": "",
        "controller/law.py": "import controller.process\n",
        "controller/tune.py": "from controller import process\nfrom controller.law import x\n",
        "controller/process/__init__.py": "",
        "controller/process/core.py": """\
            import runtime.clock
            from runtime import clock
            from controller.process.driver import run
            from controller.process import bus_side, util
            import controller.law
        """,
        "controller/process/bus_side.py": "import runtime.clock\nfrom . import core\n",
        "controller/process/driver.py": "from .bus_side import x\n",
        "controller/process/util.py": "",
        # no supervisor/process/: its modules are not checked
        "supervisor/__init__.py": "",
        "supervisor/process.py": "",
        "supervisor/command.py": "from supervisor import process\n",
    })
    assert check_process_purity(tree) == [
        "controller/law.py:1: imports controller.process (pure module of controller -> "
        "controller.process)",
        "controller/process/core.py:1: imports runtime.clock (controller.process.core -> "
        "runtime.clock)",
        "controller/process/core.py:2: imports runtime.clock (controller.process.core -> "
        "runtime.clock)",
        "controller/process/core.py:3: imports controller.process.driver "
        "(controller.process.core -> controller.process.driver)",
        "controller/process/core.py:4: imports controller.process.bus_side "
        "(controller.process.core -> controller.process.bus_side)",
        "controller/tune.py:1: imports controller.process (pure module of controller -> "
        "controller.process)",
    ]


def test_checker_uncommented_function_import(tmp_path: Path) -> None:
    tree = _make(tmp_path, {
        "bench/__init__.py": "",
        "bench/run.py": """\
            import json
            try:
                import numpy
            except ImportError:
                numpy = None
            def a():
                import math
                # numba is slow to import
                import numba
                import os  # only here
                from bus import (  # the bus only when a run asks for it
                    codec,
                )
                x = 1
                import sys
                # two lines up is too far
                y = 2
                import zipfile
            class K:
                import re
                def m(self):
                    from bus import (
                        codec,
                    )
                    async def inner():
                        import zlib
                    "# a string, not a comment"
                    import csv
        """,
    })
    assert check_function_imports(tree) == [
        "bench/run.py:7: import math (in a())",
        "bench/run.py:15: import sys (in a())",
        "bench/run.py:18: import zipfile (in a())",
        "bench/run.py:22: from bus import codec (in K.m())",
        "bench/run.py:26: import zlib (in K.m.inner())",
        "bench/run.py:28: import csv (in K.m())",
    ]


def test_checker_comment_covers_a_block_of_imports(tmp_path: Path) -> None:
    tree = _make(tmp_path, {
        "bench/__init__.py": "",
        "bench/run.py": """\
            def a():
                # start-up: these load numba and matplotlib
                import numba
                from bus import (
                    codec,
                )
                import os
                x = 1
                import sys
            def b():
                import json
        """,
    })
    assert check_function_imports(tree) == [
        "bench/run.py:9: import sys (in a())",
        "bench/run.py:11: import json (in b())",
    ]


def test_checker_absent_packages_and_other_folders(tmp_path: Path) -> None:
    tree = _make(tmp_path, {
        "emulator/__init__.py": "import paper\nimport runtime.clock\nimport scipy\n",
        "emulator/tests/test_x.py": "import twinrig\n",
        "emulator/build/x.py": "import twinrig\n",
        "tests/test_y.py": "import twinrig\n",
        "docs/conf.py": "import twinrig\n",
    })
    assert sorted(tree.module_of) == ["emulator/__init__.py"]
    assert [t.file for i in tree.imports for t in i.targets] == [None, None]
    assert check_layers(tree) == [] and find_circles(tree) == []


def test_checker_unparsable_file_is_reported(tmp_path: Path) -> None:
    tree = _make(tmp_path, {"bus/__init__.py": "", "bus/broken.py": "def f(:\n"})
    assert len(tree.problems) == 1 and tree.problems[0].startswith("bus/broken.py:1: cannot parse")
