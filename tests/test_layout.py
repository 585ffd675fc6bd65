"""The package's structure holds what it promises: one source of each default."""
import dataclasses

from analysis.config.scene import _schema
from simcore.dem import Drive, Integrator, Material, Pour, Record
from simcore.dem.params import STANDARD_GRAVITY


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
    from pathlib import Path
    from simcore import RecordsTimeSeries, Simulation
    scenes = Path(__file__).resolve().parent.parent / "config" / "scenes"
    mc_sim = build_simulation(load(scenes / "mc_small.yaml"))
    dem_sim = build_simulation(load(scenes / "dem_small.yaml"))
    assert isinstance(mc_sim, Simulation) and isinstance(dem_sim, Simulation)
    assert isinstance(dem_sim, RecordsTimeSeries) and not isinstance(mc_sim, RecordsTimeSeries)


def test_no_import_circle_between_the_analysis_layers():
    """Each layer imports only from the layers below it (README "Layout")."""
    import ast
    from pathlib import Path
    order = ["store", "config", "run", "stats", "present", "workprecision"]
    root = Path(__file__).resolve().parent.parent / "analysis"
    for layer in order:
        for f in (root / layer).glob("*.py"):
            for node in ast.walk(ast.parse(f.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("analysis."):
                    target = node.module.split(".")[1]
                    if target in order:
                        assert order.index(target) <= order.index(layer), (f.name, node.module)
