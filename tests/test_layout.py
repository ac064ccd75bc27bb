"""The package's layout: every module imports only from its own floor or the floors below
(no upward arrows), the agents know nothing of the env but gymnasium's spaces, the barrier
maths knows only the truck model, and no module grows past 400 lines."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "safeacc"

# floors, bottom first; a module belongs to the first floor one of whose prefixes it matches
FLOORS: list[tuple[str, tuple[str, ...]]] = [
    ("base", ("safeacc", "safeacc.errors", "safeacc.constants", "safeacc.settings",
              "safeacc.io", "safeacc.console")),
    ("physics", ("safeacc.truck", "safeacc.truck_params", "safeacc.cycles", "safeacc.shifting")),
    ("safety maths", ("safeacc.safety.admissible", "safeacc.safety.barriers",
                      "safeacc.safety.stopping",
                      "safeacc.safety.certificate", "safeacc.safety.algorithm1")),
    ("agents", ("safeacc.agents",)),
    ("env", ("safeacc.envs", "safeacc.metrics")),
    ("env users", ("safeacc.controllers", "safeacc.safety.wrappers", "safeacc.safety",
                   "safeacc.rollout")),
    ("experiment library", ("safeacc.safety.certify", "safeacc.safety.worstcase",
                            "safeacc.safety.plant",
                            "safeacc.safety.stress", "safeacc.plots",
                            "safeacc.evaluate", "safeacc.pretrained", "safeacc.bound")),
    ("training and pipelines", ("safeacc.training", "safeacc.selection", "safeacc.report",
                                "safeacc.boundtable",
                                "safeacc.reproduce", "safeacc.sweep")),
    ("command line", ("safeacc.cli", "safeacc.__main__")),
]


def module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def floor(name: str) -> int:
    best, best_len = None, -1
    for i, (_, prefixes) in enumerate(FLOORS):
        for p in prefixes:
            if (name == p or name.startswith(p + ".")) and len(p) > best_len:
                best, best_len = i, len(p)
    assert best is not None, f"{name} is on no floor"
    return best


def imports(path: Path) -> set[str]:
    """Every safeacc module a file imports, at module level or inside functions."""
    out = set()
    tree = ast.parse(path.read_text())
    pkg = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("safeacc")}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                                + ([base] if base else []))
            if base.startswith("safeacc"):
                for a in node.names:  # `from safeacc.x import y` may name a submodule y
                    sub = f"{base}.{a.name}"
                    out.add(sub if (SRC.parent / sub.replace(".", "/")).with_suffix(".py").is_file()
                            or (SRC.parent / sub.replace(".", "/")).is_dir() else base)
    return out


MODULES = {module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def test_no_upward_arrows() -> None:
    up = []
    for name, path in MODULES.items():
        for dep in imports(path):
            if floor(dep) > floor(name):
                up.append(f"{name} ({FLOORS[floor(name)][0]}) -> {dep} ({FLOORS[floor(dep)][0]})")
    assert not up, "\n".join(up)


def test_agents_know_only_spaces_and_the_barriers_only_the_truck() -> None:
    for name, path in MODULES.items():
        deps = imports(path)
        if name.startswith("safeacc.agents"):
            assert all(floor(d) == 0 or d.startswith("safeacc.agents") for d in deps), name
        if floor(name) == 2:
            assert all(floor(d) == 0 or d == "safeacc.truck" or floor(d) == 2
                       for d in deps), (name, deps)
        if name.startswith("safeacc.safety") and name != "safeacc.safety.wrappers":
            assert "gymnasium" not in path.read_text(), name


def test_no_module_over_400_lines() -> None:
    big = {n: len(p.read_text().splitlines()) for n, p in MODULES.items()}
    assert max(big.values()) <= 400, sorted(big.items(), key=lambda kv: -kv[1])[:3]
