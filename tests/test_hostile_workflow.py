"""Hostile input through the workflow: paths with spaces quoted into no command, and
deleted, truncated and modified files seen before any job and rebuilt bit for bit."""

from hostile_helpers import MC_TINY, ROOT, cli, write_config


def test_the_workflow_runs_a_scene_whose_path_has_spaces_and_quotes_nothing_into_a_command(tmp_path):
    """One segment job through Snakemake's shell: the scene path with spaces, quoted."""
    import subprocess
    import sys
    scene = tmp_path / "my scenes" / "tiny bed.yaml"
    scene.parent.mkdir()
    scene.write_text(MC_TINY.read_text())
    cfg = {"sweeps": {"s": {"scene": "my scenes/tiny bed.yaml", "seeds": 1, "taps": 0,
                            "sweep": {"tap.gamma": [0.2]}}}}
    write_config(tmp_path, cfg)
    target = "results/segments/s/gamma~0.2/seed~0/taps~0-0.nc"
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(tmp_path),
                           "--configfile", str(tmp_path / "sweep.yaml"), "--cores", "1", target],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert (tmp_path / target).is_file()
    assert not list((tmp_path / "results" / "segments").rglob(".*"))      # no lock or probe left behind

def test_the_workflow_rebuilds_deleted_truncated_and_modified_files_and_the_catalog_agrees(capsys, tmp_path):
    """One realization in two segment jobs: deleted, truncated (a segment) and modified
    files are seen before any job (set aside, named), rebuilt bit for bit, and the
    catalog and `pull` never report a damaged file as good."""
    import re
    import shutil
    import subprocess
    import sys
    import netCDF4
    from analysis.store.merge import CatalogWriter
    from test_realization import assert_same_realization
    cfg = {"sweeps": {"s": {"scene": str(MC_TINY), "seeds": 1, "taps": 2, "segment": {"taps": 1},
                            "sweep": {"tap.gamma": [0.2]}, "analyses": ["nu_vs_tap"]}}}
    write_config(tmp_path, cfg)

    def snakemake(*extra):
        proc = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(tmp_path),
                               "--configfile", str(tmp_path / "sweep.yaml"), "--cores", "1", *extra],
                              capture_output=True, text=True, cwd=tmp_path)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        return proc.stdout + proc.stderr

    def planned():
        out = snakemake("-n")
        return {} if "Nothing to be done" in out else {
            r: int(n) for r, n in re.findall(r"^(simulate_mc|realization|aggregate)\s+(\d+)$", out, re.M)}

    snakemake()
    real = tmp_path / "results/realizations/s/gamma~0.2/seed~0.nc"
    segs = sorted((tmp_path / "results/segments/s/gamma~0.2/seed~0").glob("taps~*.nc"))
    assert [p.name for p in segs] == ["taps~0-1.nc", "taps~2-2.nc"]
    keep = tmp_path / "keep"
    keep.mkdir()
    for f in [real] + segs:
        shutil.copyfile(f, keep / f.name)
    cat = CatalogWriter(tmp_path / "results/catalog.sqlite")

    real.unlink()                                                   # deleted
    segs[1].write_bytes(segs[1].read_bytes()[:3000])               # truncated segment
    with netCDF4.Dataset(segs[0], "a") as ds:                       # modified segment
        ds["nu"][0] = 0.5
    out = snakemake("-n")                                           # seen before any job, named; nothing moved
    assert "taps~0-1.nc" in out and "taps~2-2.nc" in out and "sets it aside" in out
    assert not list(segs[0].parent.glob("*.corrupt-*"))
    assert dict(re.findall(r"^(simulate_mc|realization)\s+(\d+)$", out, re.M)) == {"realization": "1", "simulate_mc": "2"}
    rc, err = cli(capsys, "pull", "--db", tmp_path / "results/catalog.sqlite", "--sweep", "s", "--out", tmp_path / "p.nc")
    assert rc == 2 and real.name in err and "gone" in err and "rerun the workflow" in err, err
    snakemake()
    assert len(list(segs[0].parent.glob("*.corrupt-*"))) == 2      # set aside by the run: kept, not deleted
    for f in [real] + segs:
        assert_same_realization(f, keep / f.name)                   # rebuilt bit for bit
    assert cat.realizations(columns=["status"])["status"][0] == "complete" and cat.sync() == 0

    with netCDF4.Dataset(real, "a") as ds:                          # modified realization
        ds["nu"][0] = 0.5
    rc, err = cli(capsys, "pull", "--db", tmp_path / "results/catalog.sqlite", "--sweep", "s", "--out", tmp_path / "p.nc")
    assert rc == 2 and real.name in err and "SHA-256" in err and "rerun the workflow" in err
    assert planned() == {"realization": 1, "aggregate": 1}          # to be set aside and combined again
    subprocess.run([sys.executable, "-m", "analysis.cli", "catalog", "--db", str(tmp_path / "results/catalog.sqlite"),
                    "--sync", "--columns", "path"], check=True, capture_output=True)
    assert cat.realizations(columns=["status"])["status"][0] == "modified"
