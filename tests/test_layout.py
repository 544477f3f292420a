"""The package's layout is a promise to users: ``import gotrack_cv`` is the library alone (no
front door, no scipy.spatial), its public names are the ones in ``__all__``, every layer imports only
the layers below it, and old import paths of moved modules still work for a release."""
import ast
import subprocess
import sys
import types
import warnings
from pathlib import Path

import pytest

import gotrack_cv as gt

PKG = Path(gt.__file__).parent

# each subpackage may import the ones listed (and itself); app/ sits on top and may import anything
ALLOWED = {
    "core": set(),
    "data": {"core"},
    "viz": {"core"},
    "cues": {"core"},
    "fit": {"core", "cues"},
    "learned": {"core"},
    "matchers": {"core", "learned"},
    "pose": {"core", "fit", "learned", "matchers"},
    "tracking": {"core", "cues", "fit", "pose"},
}


def test_import_gotrack_cv_loads_neither_app_nor_scipy_spatial():
    code = ("import sys, gotrack_cv; print(sorted(m for m in sys.modules "
            "if m.startswith(('gotrack_cv.app', 'scipy.spatial'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_all_lists_exactly_the_public_names():
    assert len(set(gt.__all__)) == len(gt.__all__)
    missing = [n for n in gt.__all__ if not hasattr(gt, n)]
    assert not missing
    public = {n for n, v in vars(gt).items() if not n.startswith("_") and not isinstance(v, types.ModuleType)}
    assert public <= set(gt.__all__), f"public but not in __all__: {sorted(public - set(gt.__all__))}"
    # the front door and the layers are not re-exported as names
    assert not {"app", "core", "tracking", "pose", "cues", "fit"} & set(gt.__all__)
    assert set(gt.viz.__all__) <= set(dir(gt.viz)) and "draw_pose" in gt.viz.__all__


def _imported_layers(path: Path) -> set[str]:
    """Subpackages of gotrack_cv that a module imports (relative or absolute, top level or lazy)."""
    layer = path.relative_to(PKG).parts[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level == 0:
                parts = (node.module or "").split(".")
                if parts[0] == "gotrack_cv":
                    found.add(parts[1] if len(parts) > 1 else "<root>")
            elif node.level == 1:
                found.add(layer)
            elif node.level == 2:
                found |= {node.module.split(".")[0]} if node.module else {a.name for a in node.names}
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "gotrack_cv":
                    found.add(parts[1] if len(parts) > 1 else "<root>")
    return found - {layer}


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_each_layer_imports_only_the_layers_below(layer):
    bad = {f"{p.relative_to(PKG)} -> {sorted(_imported_layers(p) - ALLOWED[layer])}"
           for p in (PKG / layer).rglob("*.py") if _imported_layers(p) - ALLOWED[layer]}
    assert not bad


ALIASES = ("metrics", "io", "viz")  # app/<name>.py: the old paths of moved modules, for users only


def test_app_reaches_the_library_through_its_layers_not_the_root_or_the_aliases():
    bad = []
    for p in (PKG / "app").rglob("*.py"):
        if p.stem in ALIASES:
            continue
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level == 1 and (
                    node.module in ALIASES or (not node.module and {a.name for a in node.names} & set(ALIASES))):
                bad.append(f"{p.name}: from .{node.module or ''} import ...")
        if "<root>" in _imported_layers(p):
            bad.append(f"{p.name}: imports the package root")
    assert not bad


@pytest.mark.parametrize("old, new", [("gotrack_cv.app.metrics", gt.metrics), ("gotrack_cv.app.viz", gt.viz),
                                      ("gotrack_cv.app.io", gt.load_pose.__module__)])
def test_old_module_paths_still_import_with_a_warning(old, new):
    sys.modules.pop(old, None)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        mod = __import__(old, fromlist=["_"])
    new = sys.modules[new] if isinstance(new, str) else new
    assert mod is new
    assert any(issubclass(x.category, DeprecationWarning) and old in str(x.message) for x in w)


def test_the_installed_models_package_holds_model_files_not_scripts():
    """setup.py installs models/ as gotrack_cv.models, so any script there would ship in the wheel;
    the export and training scripts live in tools/."""
    models = PKG.parent / "models"
    if not models.is_dir():
        pytest.skip("an installed copy: no repository models/ folder beside the package")
    assert sorted(p.name for p in models.glob("*.py")) == ["__init__.py"]
    assert {"export_xfeat.py", "train_gotrack.py", "gotrack_net.py"} <= {p.name for p in (PKG.parent / "tools").glob("*.py")}
