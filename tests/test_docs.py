"""The documentation says what the repository holds: the configuration reference names
exactly the keys of the schemas, the front door stays short, every configuration a page
names exists, and the repository cites nothing outside itself."""
import re
import subprocess
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
SCHEMAS = ROOT / "analysis" / "config" / "schemas"
REFERENCE = ROOT / "docs" / "CONFIGURATION.md"
README_MAX_LINES = 150


def schema_keys(schema):
    """Every key path a schema allows, dotted; a name the user chooses (a sweep's name, a
    swept key) is `*`.  Follows `$ref`, the branches of `oneOf` / `anyOf` and the `then` of
    `allOf` (model-specific defaults)."""
    keys = set()

    def walk(node, prefix):
        if "$ref" in node:
            node = schema["$defs"][node["$ref"].rsplit("/", 1)[-1]]
        for branch in node.get("oneOf", []) + node.get("anyOf", []):
            walk(branch, prefix)
        for item in node.get("allOf", []):
            walk(item.get("then", {}), prefix)
        for name, sub in node.get("properties", {}).items():
            keys.add(prefix + name)
            walk(sub, prefix + name + ".")
        if isinstance(node.get("additionalProperties"), dict):
            keys.add(prefix + "*")
            walk(node["additionalProperties"], prefix + "*.")

    walk(schema, "")
    return keys


def reference_keys(text):
    """The key paths of the reference's tables headed `Key`, split by section: those under
    "## Sweep configuration reference" and those under "## Scene reference"; a `<name>`
    part is `*`."""
    sections, current, in_key_table = {}, None, False
    for line in text.splitlines():
        if line.startswith("## "):
            current, in_key_table = line[3:].strip(), False
            continue
        if not line.startswith("|"):
            in_key_table = False
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[0] == "Key":
            in_key_table = True
            continue
        if not in_key_table or set(cells[0]) <= set("-: "):
            continue
        match = re.fullmatch(r"`([^`]+)`", cells[0])
        assert match, f"a row of a Key table must start with one `key.path`: {line!r}"
        sections.setdefault(current, []).append(re.sub(r"<[^>]+>", "*", match.group(1)))
    return sections


@pytest.mark.parametrize("schema_file, section", [("sweeps.schema.yaml", "Sweep configuration reference"),
                                                  ("scene.schema.yaml", "Scene reference")])
def test_the_configuration_reference_names_exactly_the_keys_of_the_schema(schema_file, section):
    schema = yaml.safe_load((SCHEMAS / schema_file).read_text())
    listed = reference_keys(REFERENCE.read_text()).get(section, [])
    in_schema = schema_keys(schema)
    assert not in_schema - set(listed), f"keys of {schema_file} missing from docs/CONFIGURATION.md"
    assert not set(listed) - in_schema, f"docs/CONFIGURATION.md lists keys {schema_file} does not have"
    twice = sorted({k for k in listed if listed.count(k) > 1})
    assert not twice, f"keys listed twice in docs/CONFIGURATION.md: {twice}"


def test_the_key_walk_finds_nested_chosen_and_referenced_keys():
    schema = {"properties": {"a": {"properties": {"b": {}}},
                             "m": {"additionalProperties": {"properties": {"x": {"$ref": "#/$defs/s"}}}}},
              "allOf": [{"if": {}, "then": {"properties": {"c": {}}}}],
              "$defs": {"s": {"oneOf": [{"type": "integer"}, {"properties": {"k": {}}}]}}}
    assert schema_keys(schema) == {"a", "a.b", "m", "m.*", "m.*.x", "m.*.x.k", "c"}


def test_the_readme_is_a_front_door():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines, at most {README_MAX_LINES}"


def _pages():
    return [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))


# a configuration path: config/... or .test/config/..., not inside a longer path
# (analysis/config/schemas/...) and not a pattern (config/scenes/*.yaml)
CONFIG_PATH = re.compile(r"(?<![\w./-])((?:\.test/)?config/[\w./-]*\.yaml)")
CONFIGFILE = re.compile(r"--configfile[ =]+([\w./-]+)")


def test_every_configuration_the_pages_name_exists():
    missing = []
    for page in _pages():
        text = page.read_text()
        for path in set(CONFIG_PATH.findall(text)) | set(CONFIGFILE.findall(text)):
            if not (ROOT / path).is_file():
                missing.append(f"{page.relative_to(ROOT)}: {path}")
    assert not missing, "pages name configurations that do not exist:\n" + "\n".join(sorted(missing))


def test_the_config_path_patterns_find_what_a_command_names():
    text = ("snakemake --configfile config/paper_mc.yaml; taprelax simulate .test/config/scenes/mc_tiny.yaml; "
            "analysis/config/schemas/scene.schema.yaml; config/scenes/*.yaml")
    assert set(CONFIG_PATH.findall(text)) == {"config/paper_mc.yaml", ".test/config/scenes/mc_tiny.yaml"}
    assert CONFIGFILE.findall(text) == ["config/paper_mc.yaml"]


# what a self-contained repository does not cite: a project brief outside it, or an
# issue tracker it does not have (the strings are built so that this file does not match)
OUTSIDE = [re.compile(re.escape("SPEC" + ".md")), re.compile(r"\bissues? ?#?\d+", re.IGNORECASE)]
EXEMPT = {"CHANGELOG.md"}


def test_no_tracked_file_cites_an_issue_or_a_brief_outside_the_repository():
    try:
        listed = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    hits = []
    for name in filter(None, listed.decode().split("\0")):
        path = ROOT / name
        if name in EXEMPT or not path.is_file():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue                                   # a binary file
        for number, line in enumerate(text.splitlines(), 1):
            if any(p.search(line) for p in OUTSIDE):
                hits.append(f"{name}:{number}: {line.strip()[:100]}")
    assert not hits, "files citing an issue number or an outside brief:\n" + "\n".join(hits)
