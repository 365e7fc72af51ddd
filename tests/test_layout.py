"""The package floors (README "Layout"): each package imports only the packages below it, and no private name
(`_x`) of one package is used in another."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# bottom to top; a package may import itself and the ones before it
FLOORS = ("export", "configs", "data_prep", "ctxjax", "eval", "train")
ROBOT = ROOT / "export" / "robot"


def package_of(path: Path) -> str:
    rel = path.relative_to(ROOT)
    return rel.parts[0].removesuffix(".py")


def project_files() -> list:
    files = [ROOT / "train.py"]
    for pkg in FLOORS[:-1]:
        files += sorted(p for p in (ROOT / pkg).rglob("*.py") if "ros" not in p.relative_to(ROOT / pkg).parts[:1])
    return files


def imports(tree: ast.AST) -> list:
    """(module, names, line) of every absolute import, wherever it is (inside functions too)."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.module, [a.name for a in node.names], node.lineno))
        elif isinstance(node, ast.Import):
            out.extend((a.name, [], node.lineno) for a in node.names)
    return out


def module_aliases(tree: ast.AST) -> dict:
    """{local name: imported project module} for `import a.b as x`, `from a import b` (b a module) and the like."""
    aliases = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for a in node.names:
                target = f"{node.module}.{a.name}"
                if (ROOT / Path(*target.split("."))).with_suffix(".py").is_file() or (ROOT / Path(*target.split("."))).is_dir():
                    aliases[a.asname or a.name] = target
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.asname:
                    aliases[a.asname] = a.name
    return aliases


def violations(files) -> tuple:
    upward, private = [], []
    for f in files:
        here = package_of(f)
        tree = ast.parse(f.read_text(), str(f))
        for module, names, line in imports(tree):
            top = module.split(".")[0]
            if top not in FLOORS or top == here:
                continue
            if FLOORS.index(top) > FLOORS.index(here):
                upward.append(f"{f.relative_to(ROOT)}:{line} {here} imports {module}")
            private += [f"{f.relative_to(ROOT)}:{line} {module}.{n}" for n in names if n.startswith("_")
                        and not n.startswith("__")]
        aliases = module_aliases(tree)
        for node in ast.walk(tree):  # module._name across a package boundary
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.attr.startswith("_")
                    and not node.attr.startswith("__") and node.value.id in aliases):
                target = aliases[node.value.id].split(".")[0]
                if target in FLOORS and target != here:
                    private.append(f"{f.relative_to(ROOT)}:{node.lineno} {aliases[node.value.id]}.{node.attr}")
    return upward, private


def test_no_package_imports_a_package_above_it_or_another_ones_private_names():
    upward, private = violations(project_files())
    assert not upward, "upward imports:\n" + "\n".join(upward)
    assert not private, "private names across packages:\n" + "\n".join(private)


@pytest.mark.parametrize("case, expected", [
    ("from eval import metrics\n", ("upward",)),                 # in data_prep: eval is above it
    ("from data_prep.tracks import _line_of\n", ("private",)),   # in eval: a private name of data_prep
    ("from data_prep import tracks\ntracks._line_of\n", ("private",)),
    ("from export.robot import runtime\nruntime.MAGIC\n", ()),   # downward and public: fine
])
def test_the_rule_finds_what_it_should(tmp_path, monkeypatch, case, expected):
    """The checker itself, on files written into a copy of the layout's folder names."""
    import sys

    module = sys.modules[__name__]
    pkg = "data_prep" if "eval import" in case else "eval"
    (tmp_path / pkg).mkdir()
    f = tmp_path / pkg / "probe.py"
    f.write_text(case)
    for sub in ("data_prep", "export/robot"):  # so that module_aliases sees tracks/runtime as modules
        (tmp_path / sub).mkdir(parents=True, exist_ok=True)
    (tmp_path / "data_prep" / "tracks.py").write_text("")
    (tmp_path / "export" / "robot" / "runtime.py").write_text("")
    monkeypatch.setattr(module, "ROOT", tmp_path)
    upward, private = violations([f])
    assert (("upward",) if upward else ()) + (("private",) if private else ()) == expected


def test_the_robot_folder_imports_only_itself():
    """export/robot/ is what is copied to the robot: numpy and the standard library, and its own files."""
    siblings = {p.stem for p in ROBOT.glob("*.py")}
    for f in ROBOT.glob("*.py"):
        for module, _, line in imports(ast.parse(f.read_text())):
            top = module.split(".")[0]
            if top == "export":
                assert module.startswith("export.robot"), f"{f.name}:{line} imports {module}"
            elif top in FLOORS:
                pytest.fail(f"{f.name}:{line} imports {module}")
            else:
                assert top in siblings or top in {"numpy", "json", "zipfile", "math", "collections", "threading",
                                                  "time", "gc", "struct", "__future__"}, f"{f.name}:{line} imports {module}"
