"""The package arrows of docs/architecture.md: import-linter's contracts, and no import cycle at all."""

import subprocess
import sys
from pathlib import Path

import grimp

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("app", "exo_driver", "protocols", "db")


def lint_imports(tree: Path) -> subprocess.CompletedProcess:
    lint = Path(sys.executable).with_name("lint-imports")
    return subprocess.run(
        [str(lint), "--config", str(tree / "pyproject.toml")],
        cwd=tree,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"},
    )


def copy_of_the_tree(tmp_path: Path) -> Path:
    for package in PACKAGES:
        subprocess.run(["cp", "-r", str(ROOT / package), str(tmp_path / package)], check=True)
    (tmp_path / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text())
    return tmp_path


def import_cycles(*packages: str) -> list[list[str]]:
    """Each group of modules that import each other round in a circle (Tarjan's strongly
    connected components), counting imports inside functions too: a cycle hidden in a function
    is still a cycle."""
    graph = grimp.build_graph(*packages)
    modules = graph.modules
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        for imported in graph.find_modules_directly_imported_by(module) & modules:
            if imported not in index:
                visit(imported)
                low[module] = min(low[module], low[imported])
            elif imported in stack:
                low[module] = min(low[module], index[imported])
        if low[module] == index[module]:
            group = [stack.pop()]
            while group[-1] != module:
                group.append(stack.pop())
            if len(group) > 1:
                cycles.append(sorted(group))

    for module in sorted(modules):
        if module not in index:
            visit(module)
    return cycles


def test_import_contracts_hold():
    result = lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


def test_a_forbidden_import_breaks_the_contract(tmp_path):
    """The contract is live: a copy of the tree with db importing exo_driver must fail."""
    tree = copy_of_the_tree(tmp_path)
    (tree / "db" / "sneaky.py").write_text("import exo_driver.model.fam\n")
    result = lint_imports(tree)
    assert result.returncode != 0
    assert "db never reaches the driver" in result.stdout


def test_a_layer_importing_one_above_it_breaks_the_layers_contract(tmp_path):
    """The physics model taking a constant from the simulated finger is an arrow reversed."""
    tree = copy_of_the_tree(tmp_path)
    pump = tree / "exo_driver" / "model" / "pump.py"
    pump.write_text(pump.read_text() + "\nfrom exo_driver.sim.simulated_finger import WATCHDOG_S\n")
    result = lint_imports(tree)
    assert result.returncode != 0
    assert "exo_driver.model.pump -> exo_driver.sim.simulated_finger" in result.stdout


def test_no_module_of_the_project_imports_itself_round_a_circle():
    assert import_cycles(*PACKAGES) == []


def test_a_cycle_is_found_even_inside_a_function(tmp_path, monkeypatch):
    (tmp_path / "loop").mkdir()
    (tmp_path / "loop" / "__init__.py").write_text("")
    (tmp_path / "loop" / "first.py").write_text("import loop.second\n")
    (tmp_path / "loop" / "second.py").write_text("def later():\n    import loop.first\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert import_cycles("loop") == [["loop.first", "loop.second"]]
