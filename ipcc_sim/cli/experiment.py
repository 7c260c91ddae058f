"""``ipcc-sim experiment``: run, continue or summarise an experiment grid (configs × seeds)."""

from __future__ import annotations

import argparse

from ipcc_sim.cli.outputs import check_outputs
from ipcc_sim.devices import DEVICE_HELP, DEVICES

HELP = "run an experiment grid (datasets, training runs × seeds, evaluation) and tabulate it"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "action",
        choices=("run", "summarize", "export", "list", "show"),
        help="what to do (export: copy OUT's small committable files to --export DIR)",
    )
    parser.add_argument(
        "spec",
        nargs="?",
        default=None,
        help="bundled spec name (see `experiment list`) or a JSON file; summarize: default OUT's own",
    )
    parser.add_argument("--out", default=None, help="experiment directory (run/summarize)")
    parser.add_argument("--data-root", default=None, help="dataset directory root (default OUT/data)")
    parser.add_argument("--workers", type=int, default=1, help="parallel runs (one torch thread each)")
    parser.add_argument("--runs", default="", help="only these runs (comma-separated names; default: all)")
    parser.add_argument("--seeds", default="", help="only these seeds (comma-separated; default: all)")
    parser.add_argument("--dry-run", action="store_true", help="print the grid and exit")
    parser.add_argument(
        "--device",
        default="auto",
        choices=DEVICES,
        help=DEVICE_HELP,
    )
    parser.add_argument(
        "--stop-after",
        type=float,
        default=None,
        metavar="SECONDS",
        help="start no run after this many seconds (runs in flight finish; the rest stay missing)",
    )
    parser.add_argument(
        "--from",
        dest="from_export",
        default=None,
        metavar="DIR",
        help="run: first seed OUT from an export (its runs count as complete and are not retrained)",
    )
    parser.add_argument(
        "--export",
        default=None,
        metavar="DIR",
        help="run/summarize/export: copy every complete run's small files to DIR (docs/results/NAME)",
    )


def _csv_ints(text: str, flag: str) -> tuple[int, ...]:
    from ipcc_sim.errors import UserError

    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UserError(f"{flag}: expected comma-separated integers, got {text!r}") from None


def run(args: argparse.Namespace) -> int:
    import json

    from ipcc_sim.errors import UserError
    from ipcc_sim.experiments import bundled_specs, load_spec, run_experiment, summarise_experiment

    if args.action == "list":
        for name in bundled_specs():
            spec = load_spec(name)
            print(f"{name}: {len(spec.runs)} run(s) x {len(spec.seeds)} seed(s) — {spec.description}")
        return 0
    from pathlib import Path

    if args.action in ("summarize", "export"):
        from ipcc_sim.experiments.runner import check_experiment_file, load_experiment_dir

        if not args.out:
            raise UserError(f"experiment {args.action}: --out DIR is required")
        if args.action == "export" and not args.export:
            raise UserError("experiment export: --export DIR is required")
        out = Path(args.out)
        check_outputs(dirs=[out, args.export])  # rewrites OUT/tables.md
        spec = load_experiment_dir(out)
        if args.spec:  # another title/description/tables may be given; the grid must match
            spec = load_spec(args.spec)
            check_experiment_file(spec, out, write=False)
        doc = summarise_experiment(spec, out)
        return _report(out, doc, args.export)
    if not args.spec:
        raise UserError(f"experiment {args.action}: give a spec name or file (bundled: {bundled_specs()})")
    spec = load_spec(args.spec)
    if args.action == "show" or args.dry_run:
        print(json.dumps(spec.to_dict(), indent=2))
        for r in spec.grid():
            print(
                f"{r.key}: head={r.config.model.head} reg={r.config.model.reg} epochs={r.config.epochs} "
                f"data={','.join(spec.run_data(r.name))} baseline={spec.baseline_of(r.name)}"
            )
        return 0
    if not args.out:
        raise UserError(f"experiment {args.action}: --out DIR is required")
    check_outputs(dirs=[args.out, args.data_root, args.export])
    if args.from_export:
        from ipcc_sim.experiments.export import seed_from_export

        seeded = seed_from_export(args.from_export, args.out)
        print(f"seeded {args.out} from {args.from_export}: {len(seeded)} complete run(s)", flush=True)
    doc = run_experiment(
        spec,
        args.out,
        data_root=args.data_root,
        workers=args.workers,
        only_runs=tuple(x for x in args.runs.split(",") if x),
        only_seeds=_csv_ints(args.seeds, "--seeds"),
        device=args.device,
        stop_after=args.stop_after,
    )
    return _report(Path(args.out), doc, args.export)


def _report(out, doc: dict, export: str | None = None) -> int:
    print((out / "tables.md").read_text())
    if export:
        from ipcc_sim.experiments.export import export_experiment

        res = export_experiment(out, export)
        print(f"exported {len(res['exported'])} complete run(s) to {export}", flush=True)
    if doc["missing"]:
        print(f"{len(doc['missing'])} run(s) not complete yet: {', '.join(doc['missing'])}", flush=True)
    return 0
