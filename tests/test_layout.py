"""The repository's two distributions: the plugin `lerobot_contrastive` (the root pyproject.toml, what LeRobot
loads) never imports the research harness `lerobot_contrastive_harness` (harness/), the harness has no import
cycle, and the plugin's wheel ships the plugin only."""

import ast
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PLUGIN = REPO / "lerobot_contrastive"
HARNESS = REPO / "harness" / "lerobot_contrastive_harness"


def modules(package_dir: Path) -> dict[str, Path]:
    """Dotted module name -> file of every module of the package in `package_dir` (a package is its __init__)."""
    found = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = path.relative_to(package_dir.parent).with_suffix("").parts
        found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def imported(path: Path, name: str, is_package: bool) -> set[str]:
    """Every module name an import statement of the file names, at any depth (function-level imports included:
    they close a cycle as surely once called): `import a.b` -> a.b; `from a import b` -> a and a.b (a.b is kept
    only where it is a module, by the caller); relative imports resolved against the module `name`."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                source = ".".join([*base, *([node.module] if node.module else [])])
            else:
                source = node.module
            names.add(source)
            names.update(f"{source}.{alias.name}" for alias in node.names)
    return names


def import_graph(package_dir: Path) -> dict[str, set[str]]:
    """Module -> the modules of the same package it imports."""
    mods = modules(package_dir)
    return {
        name: {m for m in imported(path, name, path.name == "__init__.py") if m in mods and m != name}
        for name, path in mods.items()
    }


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the directed graph as [a, b, ..., a], or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (cycle := visit(start)):
            return cycle
    return None


def subpackage_graph(graph: dict[str, set[str]], root: str) -> dict[str, set[str]]:
    """The graph between the parts of package `root`: a subpackage (all its modules) or a top-level module."""

    def part(module: str) -> str:
        rest = module.removeprefix(root).lstrip(".")
        return rest.split(".")[0] if rest else "__init__"

    parts: dict[str, set[str]] = {}
    for module, targets in graph.items():
        parts.setdefault(part(module), set()).update(part(t) for t in targets if part(t) != part(module))
    return parts


def test_the_plugin_never_imports_the_harness():
    files = [*modules(PLUGIN).values(), REPO / "lerobot_policy_contrastive.py"]
    assert len(files) > 20
    offenders = []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):  # import_module
                func = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
                names = [node.args[0].value] if func in ("import_module", "__import__") else []
            offenders += [
                f"{path.relative_to(REPO)}:{node.lineno} {n}"
                for n in names
                if isinstance(n, str) and n.split(".")[0] == "lerobot_contrastive_harness"
            ]
    assert not offenders, f"the plugin imports the research harness: {offenders}"


def test_the_plugins_modules_and_subpackages_have_no_import_cycle():
    graph = import_graph(PLUGIN)
    assert "lerobot_contrastive.pusht" in graph["lerobot_contrastive.data.zarr_import"]
    assert not (cycle := find_cycle(graph)), f"import cycle between modules: {' -> '.join(cycle)}"
    parts = subpackage_graph(graph, "lerobot_contrastive")
    assert {"annotation", "data", "policy", "cli", "pusht"} <= set(parts) and "data" in parts["annotation"]
    assert not (cycle := find_cycle(parts)), f"import cycle between subpackages: {' -> '.join(cycle)}"


def test_the_harness_modules_and_subpackages_have_no_import_cycle():
    graph, h = import_graph(HARNESS), "lerobot_contrastive_harness"
    assert {f"{h}.experiments.runner", f"{h}.benchmarking.render", f"{h}.run_info"} <= set(graph)
    assert f"{h}.experiments.variants" in graph[f"{h}.experiments.results"]
    assert f"{h}.experiments.results" in graph[f"{h}.benchmarking.render"]
    assert not (cycle := find_cycle(graph)), f"import cycle between modules: {' -> '.join(cycle)}"
    parts = subpackage_graph(graph, "lerobot_contrastive_harness")
    assert {"experiments", "benchmarking", "run_info"} <= set(parts)
    assert not (cycle := find_cycle(parts)), f"import cycle between subpackages: {' -> '.join(cycle)}"


def test_the_cycle_check_finds_a_cycle_through_a_function_level_import(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.sub import b\n")
    (pkg / "sub" / "b.py").write_text("from . import c\n")
    (pkg / "sub" / "c.py").write_text("def f():\n    from ..a import f\n")
    graph = import_graph(pkg)
    assert graph["pkg.a"] == {"pkg.sub", "pkg.sub.b"} and graph["pkg.sub.b"] == {"pkg.sub", "pkg.sub.c"}
    assert find_cycle(graph) == ["pkg.a", "pkg.sub.b", "pkg.sub.c", "pkg.a"]
    assert find_cycle(subpackage_graph(graph, "pkg")) == ["a", "sub", "a"]
    (pkg / "sub" / "c.py").write_text("import pkg.sub\n")
    assert find_cycle(import_graph(pkg)) is None


def _copy_tree(src: Path, dst: Path) -> None:
    """The checkout without its virtual environment, git data and build outputs (a stale build/ would ship)."""

    def ignore(folder: str, names: list[str]) -> set[str]:
        skip = {".venv", ".git", "build", "dist", "outputs", "__pycache__", ".pytest_cache", "_work"}
        return {n for n in names if n in skip or n.endswith(".egg-info") or (Path(folder) == src and n == "data")}

    shutil.copytree(src, dst, ignore=ignore)


def test_the_plugin_wheel_ships_the_plugin_only(tmp_path):
    start = time.monotonic()
    src, out = tmp_path / "src", tmp_path / "wheel"
    _copy_tree(REPO, src)
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(out)], check=True, capture_output=True, text=True)  # fmt: skip
    (wheel,) = out.glob("lerobot_policy_contrastive-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "lerobot_contrastive/policy/modeling_contrastive_consistency.py" in names
    assert "lerobot_policy_contrastive.py" in names and "lerobot_contrastive/plugin.py" in names
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"lerobot_contrastive", "lerobot_policy_contrastive.py"}, tops
    for prefix in ("lerobot_contrastive_harness/", "harness/", "tests/", "benchmarks/", "examples/"):
        assert not [n for n in names if n.startswith(prefix)], prefix
    assert not [n for n in names if "/experiments/" in n or "/benchmarking/" in n]
    print(f"built and listed in {time.monotonic() - start:.1f} s")


def test_the_harness_imports_from_outside_the_checkout(tmp_path):
    """From its own installed distribution (scripts/setup.sh: pip install -e ./harness), not the working directory."""
    code = ("import lerobot_contrastive_harness.experiments.runner as a, lerobot_contrastive_harness.benchmarking.render"
            " as b; print(a.__file__); print(b.__file__)")  # fmt: skip
    found = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    files = [Path(line) for line in found.stdout.split()]
    assert len(files) == 2 and all(f.is_relative_to(HARNESS) for f in files), files
