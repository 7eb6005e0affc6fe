"""The package's rooms and what each may import (README, Design): runtime <- model <- kernels <- envs <- train <- the
command lines, with render beside the kernels (runtime only). Imports inside functions count too."""
import ast
from pathlib import Path

import taichi_swim

PACKAGE = Path(taichi_swim.__file__).parent
CLIS = {"taichi_swim.train.run", "taichi_swim.train.__main__", "taichi_swim.evaluate", "taichi_swim.video",
        "taichi_swim.sweep", "taichi_swim.sweep_report"}
ROOMS = ("runtime", "model", "kernels", "render", "envs", "train", "cli")
MAY_IMPORT = {
    "runtime": set(),
    "model": set(),
    "kernels": {"runtime", "model"},
    "render": {"runtime"},
    "envs": {"runtime", "model", "kernels", "render"},
    "train": {"runtime", "model", "kernels", "render", "envs"},
    "cli": set(ROOMS),
}


def room(module: str) -> str:
    if module in CLIS:
        return "cli"
    parts = module.split(".")
    return "runtime" if len(parts) == 1 or parts[1] in ("runtime", "__init__") else parts[1]


def imports(path: Path, module: str) -> list[str]:
    """Absolute names of everything ``path`` imports."""
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            names.append(".".join(base + ([node.module] if node.module else [])))
    return names


def modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(rel.parts)
        yield path, name[:-len(".__init__")] if name.endswith(".__init__") else name


def test_every_module_is_in_a_known_room():
    assert {room(name) for _, name in modules()} <= set(ROOMS)


def test_rooms_import_only_the_rooms_below_them():
    wrong = []
    for path, name in modules():
        own = room(name)
        for target in imports(path, name):
            if target.startswith("taichi_swim") and room(target) != own and room(target) not in MAY_IMPORT[own]:
                wrong.append(f"{name} ({own}) imports {target} ({room(target)})")
    assert not wrong, "\n".join(wrong)


def test_the_model_room_needs_no_taichi():
    for path, name in modules():
        if room(name) == "model":
            assert not [t for t in imports(path, name) if t.split(".")[0] in ("taichi", "torch")], name
