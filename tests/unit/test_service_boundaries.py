"""No service imports another service's internals (issue 31, item 6).

What two services share lives in ``common/`` (the map arithmetic the evaluator replays is
`common.coarse_map`, the workspace `common.workspace`). Every ``.py`` under ``services/<a>/`` is
parsed (not imported) and each import it makes, at any depth (inside functions and
``TYPE_CHECKING`` blocks too, relative ones resolved), must name ``services.<a>`` or no service
at all. The exceptions still standing are listed in `KNOWN`, each with its reason; one that no
longer occurs must be taken off the list. And ``common/`` imports no service.
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests.conftest import REPO

#: (importing service, imported module) -> why it is allowed for now.
KNOWN: dict[tuple[str, str], str] = {
    ("ros_bridge", "services.recorder.ros2bag"): "issue 31, item 6: the ROS 2 message "
    "conversion the recorder's bag export and the bridge's live view share (Converter, TYPES, "
    "STORE, LATCHED, Rosmsgs); to move to common/ with its owner",
}


def _module_of(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, root: Path) -> set[str]:
    """Every module ``path`` imports, relative imports resolved against its package:
    ``from m import x`` names ``m.x`` where x is a module of the tree under ``root``, else ``m``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    module = _module_of(path, root)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = parts[: len(parts) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                found.add(sub if _exists(root.parent, sub.split(".")) else target)
    return found


def crossings(root: Path) -> dict[tuple[str, str], list[str]]:
    """(service a, module of service b != a) -> the files of ``a`` that import it, for every
    package ``root/<a>/`` (``root`` is the ``services`` directory)."""
    out: dict[tuple[str, str], list[str]] = {}
    for service in sorted(p for p in root.iterdir() if (p / "__init__.py").exists()):
        for path in sorted(service.rglob("*.py")):
            for target in sorted(imported_modules(path, root)):
                parts = target.split(".")
                if parts[0] != root.name or len(parts) < 2 or parts[1] == service.name:
                    continue
                if not (root / parts[1]).is_dir():  # a helper of services/ itself
                    continue
                rel = str(path.relative_to(root.parent))
                files = out.setdefault((service.name, target), [])
                if rel not in files:
                    files.append(rel)
    return out


def _exists(top: Path, parts: list[str]) -> bool:
    p = top.joinpath(*parts)
    return p.with_suffix(".py").exists() or (p / "__init__.py").exists()


def test_no_service_imports_another_services_internals() -> None:
    found = crossings(REPO / "services")
    unexpected = {k: v for k, v in found.items() if k not in KNOWN}
    assert not unexpected, (
        "a service imports another's module; what two services share belongs in common/: "
        + "; ".join(f"{a} -> {m} ({', '.join(files)})" for (a, m), files in unexpected.items())
    )
    stale = sorted(set(KNOWN) - set(found))
    assert not stale, f"known exceptions that no longer occur, take them off KNOWN: {stale}"


def test_common_imports_no_service() -> None:
    """What the services share must not lean on one of them (common/ sits below services/)."""
    common = REPO / "common"
    found = {
        str(path.relative_to(REPO)): sorted(
            m for m in imported_modules(path, common) if m.split(".")[0] == "services"
        )
        for path in sorted(common.rglob("*.py"))
    }
    assert {k: v for k, v in found.items() if v} == {}


def _tree(root: Path, files: dict[str, str]) -> Path:
    services = root / "services"
    for rel, text in files.items():
        path = services / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    for pkg in {Path(rel).parts[0] for rel in files}:
        (services / pkg / "__init__.py").touch()
    (services / "__init__.py").touch()
    return services


def test_the_rule_sees_every_form_of_import(tmp_path: Path) -> None:
    """Absolute, from-package, nested, TYPE_CHECKING-only and relative imports all count;
    a service's own modules and common/ do not."""
    services = _tree(
        tmp_path,
        {
            "a/own.py": "from services.a import other\nimport common.bus\n",
            "a/other.py": "x = 1\n",
            "a/absolute.py": "import services.b.logic\n",
            "a/from_package.py": "from services.b import logic\n",
            "a/nested.py": "def f():\n    from services.b.logic import X\n    return X\n",
            "a/typing_only.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
            "    from services.c.model import M\n",
            "a/sub/relative.py": "from ...b import logic\n",
            "b/logic.py": "X = 1\n",
            "c/model.py": "M = 1\n",
        },
    )
    found = crossings(services)
    assert set(found) == {("a", "services.b.logic"), ("a", "services.c.model")}
    assert sorted(found[("a", "services.b.logic")]) == [
        "services/a/absolute.py",
        "services/a/from_package.py",
        "services/a/nested.py",
        "services/a/sub/relative.py",
    ]
    assert found[("a", "services.c.model")] == ["services/a/typing_only.py"]


def test_an_injected_import_fails_the_rule(tmp_path: Path) -> None:
    """The evaluator taking Phi_c from the map server's module, as it did before
    `common.coarse_map`, is caught."""
    services = _tree(
        tmp_path,
        {
            "evaluator/service.py": "from services.map_server.maps import CoarseMap, MapConfig\n",
            "map_server/maps.py": "from common.coarse_map import CoarseMap\n",
        },
    )
    assert crossings(services) == {
        ("evaluator", "services.map_server.maps"): ["services/evaluator/service.py"]
    }
