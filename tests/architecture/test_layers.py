"""The package's imports only point down the layers (docs/architecture.md); nothing imports upward."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "blrhac_rl"

#: Bottom to top. A module may import from its own layer and the layers before it, never from one after it.
LAYERS = [
    ["_version", "errors", "keys", "seeding", "progress", "registry", "checks", "timing", "jsonio", "locks", "parallel"],
    ["housekeep"],
    ["presets"],
    ["population"],
    ["person"],
    ["envs"],
    ["data"],
    ["modules"],
    ["objectives"],
    ["checkpoint"],
    ["training"],
    ["agents"],
    ["evaluation"],
    ["report"],
    ["assistant"],
    ["studies"],
    ["config", "benchmarks", "__init__"],
]
RANK = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def top_level(module: Path) -> str:
    return module.relative_to(PACKAGE).parts[0].removesuffix(".py")


def imported_layers(module: Path):
    """(line, top-level package name) of every intra-package import of ``module``, at any depth (late imports too)."""
    parts = module.relative_to(PACKAGE).with_suffix("").parts
    package = parts[:-1]
    tree = ast.parse(module.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(package[: len(package) - (node.level - 1)])
                target = base + (node.module.split(".") if node.module else [])
                names = [target[0]] if target else [alias.name for alias in node.names]
            elif node.module and node.module.split(".")[0] == "blrhac_rl":
                rest = node.module.split(".")[1:]
                names = [rest[0]] if rest else [alias.name for alias in node.names]
            else:
                continue
            for name in names:
                yield node.lineno, name
        elif isinstance(node, ast.Import):
            for alias in node.names:
                bits = alias.name.split(".")
                if bits[0] == "blrhac_rl" and len(bits) > 1:
                    yield node.lineno, bits[1]


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_top_level_module_has_a_layer():
    names = {top_level(m) for m in MODULES}
    assert names <= set(RANK), f"add {sorted(names - set(RANK))} to LAYERS"


@pytest.mark.parametrize("module", MODULES, ids=lambda m: str(m.relative_to(PACKAGE)))
def test_imports_point_down(module):
    here = top_level(module)
    upward = [
        f"line {line}: {here} imports {name}"
        for line, name in imported_layers(module)
        if name in RANK and RANK[name] > RANK[here]
    ]
    assert not upward, upward


def test_no_import_inside_a_function_dodges_a_cycle():
    late = []
    for module in MODULES:
        for node in ast.walk(ast.parse(module.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for inner in ast.walk(node):
                    if isinstance(inner, ast.ImportFrom) and (inner.level or (inner.module or "").startswith("blrhac_rl")):
                        late.append(f"{module.relative_to(PACKAGE)}:{inner.lineno}")
    assert late == []  # the benchmarks/ package too: each section imports at its top, and SECTIONS loads them lazily


def test_studies_and_report_never_import_the_assistant():
    """The assistant sits above agents, checkpoint and evaluation; results never depend on the web app."""
    bad = [
        f"{m.relative_to(PACKAGE)} line {line}"
        for m in MODULES
        if top_level(m) in ("studies", "report")
        for line, name in imported_layers(m)
        if name == "assistant"
    ]
    assert not bad, bad


def test_the_core_package_imports_without_the_serve_extra():
    """fastapi / uvicorn / httpx / h11 are the serve extra: only the app (and its errors, limits and researcher
    login), its uvicorn protocol, the clients and their benchmark import them."""
    heavy = ("fastapi", "uvicorn", "httpx", "starlette", "h11")
    users = sorted({
        str(m.relative_to(PACKAGE))
        for m in MODULES
        for node in ast.walk(ast.parse(m.read_text()))
        if isinstance(node, (ast.Import, ast.ImportFrom))
        and any((a.name if isinstance(node, ast.Import) else node.module or "").split(".")[0] in heavy for a in node.names)
    })
    assert users == [
        "assistant/app.py", "assistant/benchmark.py", "assistant/clients.py", "assistant/errors.py", "assistant/limits.py",
        "assistant/login.py", "assistant/protocol.py", "assistant/study_load.py"
    ], users
