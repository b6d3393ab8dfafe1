"""The camera methods never import the schedule (issue 31): they see one sweep through
`services.executive.sweep_context` (the only module of the executive they import but their
own), and the schedule imports them, never the other way round.

An ast scan of every import statement of services/executive/methods/*.py, those behind
``TYPE_CHECKING`` and inside functions included, followed through the executive's own modules
(a method importing a module that imports the schedule counts as importing it).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXECUTIVE = "services.executive"
SCHEDULE = f"{EXECUTIVE}.schedule"
METHODS = sorted((ROOT / "services" / "executive" / "methods").glob("*.py"))


def module_name(path: Path) -> str:
    """The dotted module of a file under the repository root."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(source: str, module: str, is_package: bool = False) -> set[str]:
    """Every module ``source`` (the text of ``module``) imports, relative imports resolved;
    ``from a import b`` counts as importing ``a`` and ``a.b`` (b may be a module)."""
    package = module if is_package else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return found


def _file_of(module: str) -> Path | None:
    path = ROOT.joinpath(*module.split("."))
    for candidate in (path.with_suffix(".py"), path / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def executive_closure(module: str, source: str, is_package: bool = False) -> set[str]:
    """The executive's modules that ``module`` imports, directly or through others of them."""
    todo = [m for m in imported(source, module, is_package) if m.startswith(EXECUTIVE)]
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        path = _file_of(name)
        if path is not None:
            todo.extend(
                m
                for m in imported(path.read_text(), name, path.name == "__init__.py")
                if m.startswith(EXECUTIVE)
            )
    return seen


def schedule_imports(path: Path, source: str | None = None) -> set[str]:
    """The imports of the file at ``path`` (with ``source`` instead of its text, if given)
    that reach the schedule."""
    text = path.read_text() if source is None else source
    closure = executive_closure(module_name(path), text, path.name == "__init__.py")
    return {m for m in closure if m == SCHEDULE or m.startswith(f"{SCHEDULE}.")}


def test_there_are_methods_to_check() -> None:
    names = {p.stem for p in METHODS}
    assert {"__init__", "bl_eto", "fixed", "random"} <= names


@pytest.mark.parametrize("path", METHODS, ids=lambda p: p.name)
def test_a_method_never_imports_the_schedule(path: Path) -> None:
    assert schedule_imports(path) == set()


#: What of the executive a method may import: the sweep interface and the methods package.
ALLOWED = (f"{EXECUTIVE}.sweep_context", f"{EXECUTIVE}.methods")


def _outside(path: Path, source: str | None = None) -> set[str]:
    """The executive's modules the file at ``path`` imports directly, other than `ALLOWED`."""
    text = path.read_text() if source is None else source
    names = imported(text, module_name(path), path.name == "__init__.py")
    return {
        m
        for m in names
        if m.startswith(f"{EXECUTIVE}.")
        and not any(m == a or m.startswith(f"{a}.") for a in ALLOWED)
    }


@pytest.mark.parametrize("path", METHODS, ids=lambda p: p.name)
def test_a_method_imports_only_the_sweep_interface_of_the_executive(path: Path) -> None:
    assert _outside(path) == set()


def test_an_import_of_the_config_is_outside_the_interface() -> None:
    source = METHODS[0].read_text() + "\nfrom services.executive.config import MissionConfig\n"
    assert _outside(METHODS[0], source) == {
        f"{EXECUTIVE}.config", f"{EXECUTIVE}.config.MissionConfig"
    }


INJECTED = [
    "from services.executive.schedule import Mission",
    "import services.executive.schedule",
    "from services.executive import schedule",
    "from ..schedule import MissionConfig",
    "from .. import schedule",
    "if TYPE_CHECKING:\n    from services.executive.schedule import Mission",
    "def f() -> None:\n    from services.executive.schedule import Mission",
    "from services.executive import service",  # the shell imports the schedule
]


@pytest.mark.parametrize("line", INJECTED)
@pytest.mark.parametrize("path", METHODS[:2], ids=lambda p: p.name)
def test_an_injected_import_of_the_schedule_is_found(path: Path, line: str) -> None:
    source = path.read_text() + "\n" + line + "\n"
    assert SCHEDULE in schedule_imports(path, source)


def test_the_schedule_imports_the_methods() -> None:
    """The scan sees the one direction that is allowed (so it is not blind to imports)."""
    path = ROOT / "services" / "executive" / "schedule.py"
    assert f"{EXECUTIVE}.methods" in imported(path.read_text(), SCHEDULE)
