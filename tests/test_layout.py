"""The architecture, checked: stages never import stages, no CLI command imports another
command's stage module, and every DAG stage's `dvc.yaml` deps cover every project file its
command can import (the lazy imports of its `@stage_command` function in pipeline/cli.py, the
CLI's own shared imports, and all they import in turn) or read as package data, so that
`dvc repro` reruns a stage whenever code it runs has changed."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "splatcore")
STAGES = "pipeline/stages"
CLI = "pipeline/cli.py"
DECORATOR = "stage_command"
LAUNCHER = "${distributed.launcher}"  # the prefix of the stages that run one process per GPU
# sharded by rank (extract-tokens, encode-targets, export-gaussians, answer) or DDP (train-*)
LAUNCHED = {"extract-tokens", "encode-targets", "export-gaussians", "answer", "train-ae",
            "train-splat"}  # fmt: skip


def module_file(root: Path, name: str) -> Path | None:
    """The file of module `name` (a module or a package's `__init__.py`) under `root`."""
    base = root.joinpath(*name.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def imported_modules(path: Path, root: Path, tree: ast.AST | None = None) -> set[str]:
    """Project modules `path` (or the part `tree` of it) imports anywhere in its body
    (functions included), with the parent packages Python imports on the way."""
    names: set[str] = set()
    package = ".".join(path.relative_to(root).with_suffix("").parts[:-1])
    tree = tree or ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, node.module] if node.module else parts)
            else:
                base = node.module or ""
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)  # submodules
    project = {n for n in names if n.split(".")[0] in PACKAGES and module_file(root, n)}
    return {".".join(n.split(".")[:k]) for n in project for k in range(1, n.count(".") + 2)}


def closure(paths: Path | set[Path], root: Path) -> set[Path]:
    """Every project file importing `paths` can load: modules, and the data files beside them."""
    seen: set[Path] = set()
    todo = [paths] if isinstance(paths, Path) else list(paths)
    while todo:
        current = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        todo.extend(module_file(root, m) for m in imported_modules(current, root))
    data = {
        f
        for module in seen
        for f in module.parent.iterdir()
        if f.is_file() and f.suffix not in (".py", ".pyc")
    }
    return seen | data


def is_inert(path: Path) -> bool:
    """An `__init__.py` holding at most a docstring runs nothing, so it needs no dep."""
    if path.name != "__init__.py":
        return False
    body = ast.parse(path.read_text()).body
    return all(isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) for n in body)


def command_name(cmd: str) -> str:
    """`splattalk sample-frames --x ...` -> `sample-frames` (after the launcher, if any)."""
    words = cmd.split()
    words = words[1:] if words[0] == LAUNCHER else words
    assert words[0] == "splattalk", f"stage command is not a splattalk call: {cmd}"
    return words[1]


def _decorated_name(node: ast.AST) -> str | None:
    """The command name of a `@stage_command("name")` function, else None."""
    for decorator in getattr(node, "decorator_list", []):
        if (
            isinstance(decorator, ast.Call)
            and getattr(decorator.func, "id", None) == DECORATOR
            and isinstance(decorator.args[0], ast.Constant)
        ):
            return decorator.args[0].value
    return None


def cli_imports(root: Path) -> tuple[set[str], dict[str, set[str]]]:
    """(the modules every command loads: the CLI's top-level imports and those of the
    `stage_command` wrapper; per command name, the modules its function imports)."""
    path = root / CLI
    tree = ast.parse(path.read_text(), filename=str(path))
    shared: set[str] = set()
    commands: dict[str, set[str]] = {}
    for node in tree.body:
        name = _decorated_name(node)
        if name is not None:
            commands[name] = imported_modules(path, root, node)
        elif isinstance(node, ast.Import | ast.ImportFrom) or (
            isinstance(node, ast.FunctionDef) and node.name == DECORATOR
        ):
            shared |= imported_modules(path, root, node)
    return shared, commands


def command_closure(root: Path, command: str) -> set[Path]:
    """Every project file `splattalk <command>` can load (pipeline/cli.py itself aside)."""
    shared, commands = cli_imports(root)
    assert command in commands, f"no @{DECORATOR}({command!r}) in {CLI}"
    return closure({module_file(root, m) for m in shared | commands[command]}, root)


def uncovered(root: Path, stages: dict) -> dict[str, list[str]]:
    """Per DAG stage, the project files its command can import that its deps do not cover."""
    problems = {}
    for name, stage in stages.items():
        deps = [root / (d if isinstance(d, str) else next(iter(d))) for d in stage["deps"]]
        missing = sorted(
            str(f.relative_to(root))
            for f in command_closure(root, command_name(stage["cmd"]))
            if not is_inert(f) and not any(f == d or d in f.parents for d in deps)
        )
        if missing:
            problems[name] = missing
    return problems


def stage_imports(root: Path) -> dict[str, list[str]]:
    """Stage modules that import another stage module (or the CLI), anywhere in their body."""
    found = {}
    for module in sorted((root / STAGES).glob("*.py")):
        bad = sorted(
            m
            for m in imported_modules(module, root)
            if (m.startswith("pipeline.stages.") or m == "pipeline.cli")
            and module_file(root, m) != module
        )
        if bad:
            found[module.name] = bad
    return found


def foreign_stage_imports(root: Path) -> dict[str, list[str]]:
    """CLI commands that import a stage module other than their own."""
    _, commands = cli_imports(root)
    found = {}
    for command, modules in commands.items():
        own = f"pipeline.stages.{command.replace('-', '_')}"
        bad = sorted(m for m in modules if m.startswith("pipeline.stages.") and m != own)
        if bad:
            found[command] = bad
    return found


def dag() -> dict:
    return yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


def test_no_stage_module_imports_another():
    assert stage_imports(ROOT) == {}


def test_no_command_imports_another_commands_stage():
    assert foreign_stage_imports(ROOT) == {}


def test_every_dag_stage_lists_the_code_it_runs():
    assert uncovered(ROOT, dag()) == {}


def test_only_the_sharded_and_ddp_stages_take_the_launcher_and_its_params():
    for name, stage in dag().items():
        launched = stage["cmd"].split()[0] == LAUNCHER
        assert launched == (name in LAUNCHED), name
        assert ("distributed" in stage.get("params", [])) == launched, name


def test_every_command_is_a_stage_module():
    from pipeline.cli import app

    commands = {cmd.name.replace("-", "_") for cmd in app.registered_commands}
    modules = {p.stem for p in (ROOT / STAGES).glob("*.py") if p.stem != "__init__"}
    assert commands == modules


@pytest.mark.parametrize("stage", ["export-gaussians", "answer", "train-splat"])
def test_a_planted_missing_dep_is_found(stage: str):
    stages = dag()
    stages[stage]["deps"] = [d for d in stages[stage]["deps"] if "pipeline/core" not in str(d)]
    found = uncovered(ROOT, {stage: stages[stage]})
    assert any(f.startswith("pipeline/core/") for f in found[stage])


def test_a_planted_stage_import_is_found(tmp_path: Path):
    stages = tmp_path / STAGES
    stages.mkdir(parents=True)
    for init in (tmp_path / "pipeline" / "__init__.py", stages / "__init__.py"):
        init.write_text('"""docstring only"""\n')
    (stages / "one.py").write_text("def run():\n    from pipeline.stages import two\n")
    (stages / "two.py").write_text("from pipeline.stages.one import run\n")
    assert stage_imports(tmp_path) == {
        "one.py": ["pipeline.stages.two"],
        "two.py": ["pipeline.stages.one"],
    }


def test_a_dep_a_command_pulls_in_through_the_cli_is_found(tmp_path: Path):
    """The command's own lazy imports count, not only its stage module's; so does another
    command's stage module imported."""
    for init in ("pipeline/__init__.py", "pipeline/stages/__init__.py"):
        (tmp_path / init).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / init).write_text('"""docstring only"""\n')
    (tmp_path / "pipeline/stages/one.py").write_text("def run():\n    pass\n")
    (tmp_path / "pipeline/extra.py").write_text("class OneParams:\n    pass\n")
    (tmp_path / "pipeline/two.py").write_text("X = 1\n")
    (tmp_path / CLI).write_text(
        "from pipeline import two\n\n\n"
        '@stage_command("one")\ndef one_command():\n'
        "    from pipeline.extra import OneParams\n    from pipeline.stages import one\n\n\n"
        '@stage_command("two")\ndef two_command():\n    from pipeline.stages.one import run\n'
    )
    stage = {"cmd": "splattalk one", "deps": ["pipeline/stages/one.py"]}
    assert uncovered(tmp_path, {"one": stage}) == {
        "one": ["pipeline/extra.py", "pipeline/two.py"]
    }
    assert foreign_stage_imports(tmp_path) == {"two": ["pipeline.stages.one"]}


def test_lazy_imports_and_package_data_are_in_the_closure():
    evaluate = closure(ROOT / STAGES / "evaluate.py", ROOT)
    rel = {str(p.relative_to(ROOT)) for p in evaluate}
    assert "pipeline/metrics/judge.py" in rel  # imported inside a function (the lazy judge)
    assert "pipeline/metrics/paper_results.yaml" in rel
    assert "pipeline/metrics/judge_prompt.txt" in rel
