"""The `taprelax` command line."""
import argparse
import sys

from analysis.config import scene as scenes


def _simulate(args):
    from analysis.run.runner import simulate, progress_bar
    sc = scenes.load(args.scene, args.set)
    seed = sc["seed"] if args.seed is None else args.seed
    taps = sc["taps"] if args.taps is None else args.taps
    if taps < 0:
        raise scenes.SceneError(f"--taps must be >= 0, got {taps}")
    if seed < 0:
        raise scenes.SceneError(f"--seed must be >= 0, got {seed}")
    sc["seed"], sc["taps"] = seed, taps
    cat = None
    if args.catalog:
        from analysis.store.catalog import Catalog
        cat = Catalog(args.catalog)
        cat.start(args.out, sc, seed, taps, sweep=args.sweep, swept=[k for k in args.swept.split(",") if k])
    try:
        records = simulate(sc, seed, taps, args.out, resume=args.resume, progress=progress_bar(),
                           checkpoint_seconds=args.checkpoint_seconds, checkpoint=args.checkpoint)
    except BaseException as exc:
        if cat:
            cat.failed(args.out, f"{type(exc).__name__}: {exc}")
        raise
    if cat:
        cat.complete(args.out)
    first, last = records[0], records[-1]
    wall = sum(r["wall_time"] for r in records)
    print(f"{args.out}: {sc['model']} N={sc['n_particles']} seed={seed} taps={len(records) - 1} "
          f"nu(0)={first['nu']:.4f} nu({len(records) - 1})={last['nu']:.4f} wall={wall:.1f}s")


def _where(items):
    import yaml
    out = {}
    for item in items:
        if "=" not in item:
            raise scenes.SceneError(f"--where expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def _show(df, fmt):
    if fmt == "csv":
        print(df.to_csv(index=False), end="")
    elif fmt == "json":
        print(df.to_json(orient="records", indent=1))
    else:
        print(df.to_string(index=False) if len(df) else "(no rows)")


def _catalog(args):
    from pathlib import Path
    from analysis.store.catalog import Catalog
    if not Path(args.db).exists():
        raise scenes.SceneError(f"no results database at {args.db}")
    cat = Catalog(args.db)
    if args.sync:
        cat.sync()
    if args.datasets:
        _show(cat.datasets(), args.format)
        return
    cols = [c for c in args.columns.split(",") if c] if args.columns else None
    _show(cat.realizations(model=args.model, sweep=args.sweep, status=args.status, where=_where(args.where),
                           columns=cols), args.format)


def _pull(args):
    from analysis.store.catalog import Catalog
    from analysis.stats.ensemble import pull
    ds = pull(Catalog(args.db), args.sweep, _where(args.where))
    from analysis.store.files import write_atomic
    write_atomic(ds, args.out)
    dims = ", ".join(f"{k}={v}" for k, v in ds.sizes.items())
    print(f"{args.out}: {dims}")


def _plan(args):
    from analysis.run.cost import plan
    table = plan(args.config, args.db)
    _show(table, "table")
    print(f"total: {table['jobs'].sum()} realizations, {table['core_hours'].sum():.3g} core-hours")


def _configuration_errors():
    """Errors that mean the scene asks for something impossible: exit code 2."""
    errors = [scenes.SceneError]
    try:
        from simcore.dem.params import DEMTimestepError
        errors.append(DEMTimestepError)
    except ImportError:
        pass
    return tuple(errors)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="taprelax", description="granular tapping simulations and their analysis")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("simulate", help="run one realization of a scene and write its netCDF file")
    p.add_argument("scene", help="scene YAML (see config/scenes/)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene key, e.g. --set tap.gamma=0.3 (repeatable)")
    p.add_argument("--seed", type=int, help="realization seed (default: the scene's)")
    p.add_argument("--taps", type=int, help="number of taps (default: the scene's)")
    p.add_argument("--out", required=True, help="realization file to write (.nc)")
    p.add_argument("--resume", action="store_true",
                   help="continue the realization in --out (or its .partial.nc) to --taps")
    p.add_argument("--checkpoint-seconds", type=float, default=300.0,
                   help="save progress to OUT.partial.nc this often (default 300 s)")
    p.add_argument("--checkpoint", help="kept copy of this realization: continue from it when it matches "
                   "(same scene and seed, no more taps), refresh it afterwards")
    p.add_argument("--catalog", help="results database to record the run in (e.g. results/catalog.sqlite)")
    p.add_argument("--sweep", help="sweep name recorded in the catalog")
    p.add_argument("--swept", default="", help="comma-separated swept scene keys recorded in the catalog")
    p.set_defaults(func=_simulate)

    p = sub.add_parser("catalog", help="query the results database into a table")
    p.add_argument("--db", default="results/catalog.sqlite")
    p.add_argument("--model", choices=["mc", "dem"])
    p.add_argument("--sweep")
    p.add_argument("--status", help="complete, running, failed, missing, modified")
    p.add_argument("--where", action="append", default=[], metavar="KEY=VALUE",
                   help="scene key equal to a value, e.g. --where drive.Gamma=2 (repeatable)")
    p.add_argument("--columns", help="comma-separated columns to show (any scene key too)")
    p.add_argument("--datasets", action="store_true", help="list derived datasets instead")
    p.add_argument("--sync", action="store_true", help="first re-check complete rows against their files")
    p.add_argument("--format", choices=["table", "csv", "json"], default="table")
    p.set_defaults(func=_catalog)

    p = sub.add_parser("pull", help="export an ensemble from the catalog as one netCDF cube")
    p.add_argument("--db", default="results/catalog.sqlite")
    p.add_argument("--sweep", required=True)
    p.add_argument("--where", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_pull)

    p = sub.add_parser("plan", help="estimate the cost of a sweep configuration before running it")
    p.add_argument("config", help="sweep configuration YAML (e.g. config/paper_mc.yaml)")
    p.add_argument("--db", default="results/catalog.sqlite", help="use measured wall times from here when present")
    p.set_defaults(func=_plan)
    args = parser.parse_args(argv)
    try:
        args.func(args)
    except _configuration_errors() as exc:
        print(f"taprelax: error: {exc}", file=sys.stderr)
        return 2
    except (RuntimeError, ValueError, FloatingPointError) as exc:
        print(f"taprelax: run failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
