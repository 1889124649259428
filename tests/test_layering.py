"""The package's layers: ``sb3_adrqn.common`` is the bottom one and imports nothing of the package above it."""

import ast
from pathlib import Path

import sb3_adrqn

PACKAGE = Path(sb3_adrqn.__file__).parent


def package_imports(path: Path) -> set[str]:
    """The ``sb3_adrqn`` modules a source file imports (at any depth: function-level imports count too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {name for name in found if name == "sb3_adrqn" or name.startswith("sb3_adrqn.")}


def test_common_imports_only_common():
    files = sorted((PACKAGE / "common").glob("*.py"))
    assert len(files) >= 8
    above = {
        path.name: sorted(name for name in package_imports(path) if not name.startswith("sb3_adrqn.common")) for path in files
    }
    assert {name: modules for name, modules in above.items() if modules} == {}


def test_public_wrappers_module_is_the_common_one():
    from sb3_adrqn import wrappers
    from sb3_adrqn.common import wrappers as common_wrappers

    for name in wrappers.__all__:
        assert getattr(wrappers, name) is getattr(common_wrappers, name)
