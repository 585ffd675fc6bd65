"""The package's structure holds what it promises: one source of each default, and
imports that go strictly downwards (no circle, inside a folder included)."""
import ast
import dataclasses
from pathlib import Path

from analysis.config.scene import _schema
from simcore.dem import Drive, Integrator, Material, Pour, Record
from simcore.dem.params import STANDARD_GRAVITY

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("simcore", "analysis")


def _defaults(section):
    return {k: v["default"] for k, v in _schema()["properties"][section]["properties"].items() if "default" in v}


def _dem_branch():
    (branch,) = [b["then"] for b in _schema()["allOf"] if b["if"]["properties"]["model"]["const"] == "dem"]
    return branch["properties"]


def test_the_scene_schema_and_the_dem_records_agree_on_every_default():
    """A scene's defaults come from the schema; simcore's records state their own for direct
    use.  They must be the same numbers."""
    records = {"material": Material(), "integrator": Integrator(), "record": Record()}
    for section, record in records.items():
        for key, value in _defaults(section).items():
            expected = None if (section, key) == ("integrator", "dt") else value   # "auto" = None
            assert getattr(record, key) == expected, (section, key)
    drive = Drive()
    for key, value in _defaults("drive").items():
        assert getattr(drive, key) == value, ("drive", key)
    pour = {k: v["default"] for k, v in _dem_branch()["pour"]["properties"].items()}
    assert pour == {"ke_threshold": Pour().ke_threshold, "max_time": Pour().max_time}
    assert _defaults("initial")["fill_fraction"] == Pour().fill_fraction
    assert _dem_branch()["gravity"]["default"] == STANDARD_GRAVITY
    assert {f.name for f in dataclasses.fields(Material)} == set(_defaults("material"))


def test_the_sweep_schema_names_exactly_the_registered_analysis_kinds():
    from importlib import resources
    from analysis.config.scene import read_yaml
    from analysis.present.kinds import KINDS
    schema = read_yaml(resources.files("analysis.config").joinpath("schemas/sweeps.schema.yaml").read_text())
    sweep = schema["properties"]["sweeps"]["additionalProperties"]["properties"]
    assert sweep["analyses"]["items"]["enum"] == list(KINDS)
    assert sweep["options"]["propertyNames"]["enum"] == list(KINDS)


def test_both_models_follow_the_simulation_interface():
    from analysis.config.build import build_simulation
    from analysis.config.scene import load
    from simcore import RecordsTimeSeries, Simulation
    scenes = ROOT / "config" / "scenes"
    mc_sim = build_simulation(load(scenes / "mc_small.yaml"))
    dem_sim = build_simulation(load(scenes / "dem_small.yaml"))
    assert isinstance(mc_sim, Simulation) and isinstance(dem_sim, Simulation)
    assert isinstance(dem_sim, RecordsTimeSeries) and not isinstance(mc_sim, RecordsTimeSeries)


def test_no_import_circle_between_the_analysis_layers():
    """Each layer imports only from the layers below it (README "Layout")."""
    order = ["store", "config", "run", "stats", "present", "workprecision"]

    def layer(module):
        parts = module.split(".")
        return parts[1] if len(parts) > 2 and parts[1] in order else None

    for module, targets in module_graph(ROOT, ("analysis",)).items():
        for target in targets:
            if layer(module) and layer(target):
                assert order.index(layer(target)) <= order.index(layer(module)), (module, target)


def module_graph(root, packages=PACKAGES):
    """{module: the modules of `packages` it imports} over every .py file under root/<package>.

    Every import counts, at module level or inside a function: `import a.b`, `from a.b
    import c` (an edge to a.b.c when that is a module, else to a.b) and relative imports
    (`from . import c`, `from ..x import y`).  A package's own module is its __init__.py."""
    root = Path(root)
    files = {}
    for package in packages:
        for f in (root / package).rglob("*.py"):
            parts = f.relative_to(root).with_suffix("").parts
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    graph = {}
    for name, f in files.items():
        package = name if f.name == "__init__.py" else name.rpartition(".")[0]
        edges = set()
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in files else base
                           for alias in node.names]
            else:
                continue
            edges |= {t for t in targets if t in files and t != name}
        graph[name] = edges
    return graph


def import_circle(graph):
    """One circle of the graph as [a, b, ..., a], or None when it is acyclic."""
    state, path = {}, []

    def visit(node):
        state[node] = "open"
        path.append(node)
        for target in sorted(graph[node]):
            if state.get(target) == "open":
                return path[path.index(target):] + [target]
            if target not in state:
                circle = visit(target)
                if circle:
                    return circle
        state[node] = "done"
        path.pop()
        return None

    for node in sorted(graph):
        if node not in state:
            circle = visit(node)
            if circle:
                return circle
    return None


def test_the_import_graph_finds_circles_through_imports_inside_functions(tmp_path):
    pkg = tmp_path / "analysis" / "store"
    pkg.mkdir(parents=True)
    (tmp_path / "analysis" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from analysis.store import b\n")
    (pkg / "b.py").write_text("def f():\n    from . import c\n")
    (pkg / "c.py").write_text("def g():\n    import analysis.store.a\n")
    graph = module_graph(tmp_path, ("analysis",))
    assert graph["analysis.store.a"] == {"analysis.store.b"}
    assert import_circle(graph) == ["analysis.store.a", "analysis.store.b", "analysis.store.c", "analysis.store.a"]
    (pkg / "c.py").write_text("def g():\n    from analysis.store.cf import x\n")
    assert import_circle(module_graph(tmp_path, ("analysis",))) is None


def test_no_import_circle_anywhere_in_simcore_or_analysis():
    """No module imports itself through others, inside a folder included, whether the
    imports are at module level or inside functions."""
    graph = module_graph(ROOT)
    for package in PACKAGES:
        inside = {m: {t for t in targets if t.split(".")[0] == package}
                  for m, targets in graph.items() if m.split(".")[0] == package}
        circle = import_circle(inside)
        assert circle is None, "import circle: " + " -> ".join(circle)


# the netCDF readers of xarray and netCDF4; outside analysis/store only the report opens
# files with them, and those are derived datasets and ensemble cubes, never realizations
NETCDF_OPENERS = {"xr": {"open_dataset", "open_mfdataset", "load_dataset", "open_dataarray"},
                  "netCDF4": {"Dataset", "MFDataset"}}
DERIVED_READERS = {"analysis/present/report.py"}


def test_only_the_store_opens_netcdf_files_so_it_alone_knows_the_realization_format():
    """Realization files (and parts, segments, beds) are read through analysis.store; a
    module elsewhere that opened one would depend on the format's variable names."""
    offenders = []
    files = [*(ROOT / "analysis").rglob("*.py"), *(ROOT / "workflow" / "scripts").glob("*.py"),
             *(ROOT / "benchmarks").glob("*.py")]
    for f in files:
        rel = f.relative_to(ROOT).as_posix()
        if rel.startswith("analysis/store/") or rel in DERIVED_READERS:
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                    and node.attr in NETCDF_OPENERS.get(node.value.id, ()):
                offenders.append(f"{rel}:{node.lineno}: {node.value.id}.{node.attr}")
    assert not offenders, offenders
