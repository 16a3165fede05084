"""The ``atr-jax`` command line: run, sweep, check, show, bench, analyse, variants, assets.

Bad input (unknown config key, wrong type, unknown object, a non-empty output directory
without ``--resume``, an output folder another run holds or that cannot be written, a bad
checkpoint, ...) prints one line ``atr-jax: error: ...`` naming the field and exits with code
2, writing nothing. Ctrl-C stops ``run`` at once with one line (where it stopped, how to
resume) and exit code 130 (SIGTERM: 143, SIGHUP: 129, the same way); the checkpoint, written
atomically, stays whole. JAX is imported only after device flags are set.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shlex
import signal
import sys
import threading
import time
from pathlib import Path


class UsageError(ValueError):
    """Bad input: exit code 2."""


PLATFORMS = ("cpu", "cuda", "gpu", "rocm", "tpu")


def _set_device_flags(args) -> None:
    """``--cpu-devices`` and ``--platform`` as XLA's and JAX's settings, checked: a count out of
    range, an unknown platform or one this machine does not have raises :class:`UsageError`."""
    n = getattr(args, "cpu_devices", None)
    if n is not None:
        if not 1 <= n <= 4096:
            raise UsageError(f"--cpu-devices: expected 1..4096, got {n}")
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={int(n)}".strip()
    platform = getattr(args, "platform", None)
    if platform:
        if platform not in PLATFORMS:
            raise UsageError(
                f"--platform: unknown platform {platform!r}; expected one of {PLATFORMS}"
            )
        os.environ["JAX_PLATFORMS"] = platform
        import jax

        try:
            jax.devices()
        except RuntimeError as e:
            first = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise UsageError(f"--platform: {platform!r} is not available here ({first})") from None


EXIT_PAUSED = 3  # `atr-jax run --time-limit`: paused at an iteration boundary, resumable
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT), as shells report it
# the signals that stop a run as Ctrl-C does (a batch system's preemption sends SIGTERM, a
# closed terminal SIGHUP): each exits 128 + its number, as shells report a signal's end
STOP_SIGNALS = {
    signal.SIGINT: "interrupted",
    signal.SIGTERM: "terminated",
    signal.SIGHUP: "hung up",
}
EXIT_TERMINATED = 128 + signal.SIGTERM  # 143
EXIT_HUNG_UP = 128 + signal.SIGHUP  # 129


def _config(args, **changes):
    """The run's config from ``--preset``, ``--config`` and the options shared by ``run`` and
    ``sweep`` (plus ``changes``), validated, with every mesh object checked and
    ``--time-limit`` checked: bad input raises before anything is set up or written."""
    from atr_jax.atr import config
    from atr_jax.model import objects

    if args.preset not in config.PRESETS:
        raise UsageError(
            f"--preset: unknown preset {args.preset!r}; expected one of {config.PRESET_NAMES}"
        )
    base = config.PRESETS[args.preset]
    cfg = config.load(args.config, base) if args.config else base
    changes.update({f.name: getattr(args, _flag_dest(f.name)) for f in config.FLAGS})
    for text in getattr(args, "set_one", None) or ():  # run --set NAME=VALUE
        try:
            name, (value,) = config.parse_set(text, single=True)
        except ValueError as e:
            raise UsageError(str(e)) from None
        changes[name] = value
    changes = {k: v for k, v in changes.items() if v is not None}
    if changes:
        cfg = config.from_dict(changes, cfg)
    cfg = cfg.validate()
    objects.check_entries(cfg.objects)  # a mesh that cannot work: exit 2 before set-up
    from atr_jax.runs import preflight

    # a run that would be meaningless (one contact site, an object 100 x the hand): exit 2
    preflight.refuse(cfg, log=lambda w: logging.getLogger("atr_jax").warning(w))
    if args.time_limit is not None and not (math.isfinite(args.time_limit) and args.time_limit > 0):
        raise UsageError(
            f"--time-limit: must be a finite number > 0 seconds, got {args.time_limit}"
        )
    return cfg


def _cmd_run(args) -> int:
    objs = object_args(args.objects) if args.objects else None
    cfg = _config(args, seed=args.seed, objects=objs)
    out = Path(args.out) if args.out else Path("runs") / f"{cfg.preset}-seed{cfg.seed}"
    args.out_resolved = out  # for the Ctrl-C line
    from atr_jax.atr import checkpoint
    from atr_jax.runs import driver
    from atr_jax.util import parallel

    dist = {
        "--coordinator": args.coordinator,
        "--num-processes": args.num_processes,
        "--process-id": args.process_id,
    }
    for flag, value in dist.items():
        if value is not None and not args.distributed:
            raise UsageError(f"{flag}: needs --distributed")
    mesh = None
    lock = None
    if args.distributed:
        # every process joins first; atr.run then checks --out on process 0 only (the others'
        # disks may not hold it) and stops every process on an error, writing nothing.
        parallel.initialize_distributed(args.coordinator, args.num_processes, args.process_id)
    else:
        # before any JAX work: own the folder (a second run into it fails now), check that it
        # can be written; nothing is left behind on error
        lock = checkpoint.claim_out_dir(out, args.resume)
    try:
        if args.shard or args.distributed:  # --distributed: the mesh spans every process
            mesh = parallel.chain_mesh()
        report = driver.run(
            cfg,
            out,
            resume=args.resume,
            progress=not args.quiet,
            mesh=mesh,
            time_limit=args.time_limit,
        )
    finally:
        if lock is not None:
            lock.release()
    import jax

    if report.get("paused"):
        return EXIT_PAUSED

    if jax.process_index() != 0:
        print(f"process {jax.process_index()} of {jax.process_count()} done (outputs: process 0)")
        return 0
    from atr_jax.reports import table3

    table3.print_table(report)
    wall = time.perf_counter() - args.started
    print("\n".join(summary_lines(report, out, wall)))
    return 0


def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:+.0f} %"


def summary_lines(report: dict, out: Path, wall: float) -> list[str]:
    """The closing lines of ``run``: the headline numbers of the minimum-complexity design
    against the Original, rounded, then the wall time of this command (set-up and
    iterations) and where the outputs are."""
    from atr_jax.reports import paper

    s = paper.summary(report)
    m = s["min_complexity_iteration"]
    lines = [
        f"minimum-complexity design: iteration {m} of {s['iterations_run']}; active DOFs "
        f"{s['active_dofs_original']} -> {s['active_dofs_min_complexity']}; aggregate range "
        f"{math.degrees(s['aggregate_range_original_rad']):.0f} -> "
        f"{math.degrees(s['aggregate_range_min_complexity_rad']):.0f} deg "
        f"({_pct(s['aggregate_range_change_rel'])})",
        f"mean contact energy {s['mean_energy_original']:.1f} -> "
        f"{s['mean_energy_min_complexity']:.1f} ({_pct(s['energy_change_rel'])}); quality "
        f"fraction {s['quality_fraction_original']:.2f} -> "
        f"{s['quality_fraction_min_complexity']:.2f} ({s['quality_change_pp']:+.0f} pp); "
        "planning time "
        f"({s['planning_time_measure']}) {_pct(s['planning_time_change_rel'])}",
        f"stopped because: {report['stopped_because']}",
    ]
    setup = float(report.get("setup_seconds") or 0.0)
    lines.append(
        f"done in {wall:.0f} s (set-up {setup:.0f} s, iterations "
        f"{float(report['seconds_total']):.0f} s) on {report['device']}; outputs in {out}/ "
        "(report.md, report.json, grasps_iterNN.npz, scene_iterNN_<object>.xml)"
    )
    return lines


def object_args(values) -> tuple:
    """``--objects`` values: built-in names, and mesh files (an existing file, or a name with a
    mesh suffix) as mesh objects with the default mass and friction (one line says so)."""
    from atr_jax.model import objects

    out = []
    for v in values:
        if v in objects.NAMES:
            out.append(v)
            continue
        path = Path(v)
        if not (path.is_file() or path.suffix.lower() in objects.MESH_SUFFIXES):
            raise UsageError(
                f"--objects: unknown object {v!r}; expected one of {objects.NAMES} or a mesh "
                f"file ({', '.join(objects.MESH_SUFFIXES)})"
            )
        if not path.is_file():
            raise UsageError(f"--objects: no such mesh file {v!r}")
        o = objects.MeshObject(name=path.stem, mesh=str(path.absolute()))
        print(
            f"atr-jax: --objects {v}: mesh object {o.name!r} with the defaults mass = {o.mass} "
            f"kg, friction = {o.friction}, scale = {o.scale:g} (set them in a config file's "
            "objects table)"
        )
        out.append(o)
    return tuple(out)


def _cmd_sweep(args) -> int:
    """``atr-jax sweep``: seeds x ``--set`` values, each a whole run (:mod:`atr_jax.runs.sweep`)."""
    cfg = _config(args)
    from atr_jax.runs import sweep

    spec = sweep.SweepSpec.parse(cfg, args.seeds, args.set or ())
    sweep.replicates(spec)  # every replicate's config is checked before anything is written
    args.out_resolved = Path(args.out)  # for the Ctrl-C line
    mesh = None
    if args.shard:
        from atr_jax.util import parallel

        mesh = parallel.chain_mesh()
    options = sweep.SweepOptions(
        resume=args.resume,
        progress=not args.quiet,
        mesh=mesh,
        time_limit=args.time_limit,
        batched=not args.sequential,
    )
    res = sweep.run(spec, args.out, options)
    if res["paused"]:
        print(f"sweep paused ({len(res['reports'])} replicates done); continue with --resume")
        return EXIT_PAUSED
    print(f"{len(res['reports'])} replicates; statistics in {args.out}/sweep.md and sweep.json")
    return 0


def _cmd_show(args) -> int:
    from atr_jax.model import objects
    from atr_jax.reports import render

    out = Path(args.out)
    if args.what == "hand":
        render.render_hand(path=out, backend=args.backend)
    elif args.what == "objects":
        render.render_objects_grid(out, backend=args.backend)
    elif args.what in objects.NAMES:
        render.render_object(args.what, out, backend=args.backend)
    elif Path(args.what).is_file():  # a mesh file, as `run --objects` takes it
        (entry,) = object_args([args.what])
        objects.check_entry(entry, "show")
        render.render_object(objects.load_entry(entry), out, backend=args.backend)
    else:
        raise UsageError(
            f"show: unknown target {args.what!r}; expected 'hand', 'objects', a mesh file or one "
            f"of {objects.NAMES}"
        )
    print(out)
    return 0


def _cmd_bench(args) -> int:
    from atr_jax import bench

    if args.what == "designs":
        from atr_jax.bench import designs

        if not args.run_dir or args.iterations is None:
            raise UsageError("bench designs: needs RUN_DIR and --iterations, e.g. 0,5")
        rows = designs.bench_designs(
            args.run_dir, args.iterations, log=lambda m: print(m, file=sys.stderr)
        )
        print(json.dumps(rows, default=str) if args.json else designs.ratio_table(rows))
        return 0
    if args.run_dir:
        raise UsageError(f"bench {args.what}: takes no RUN_DIR (only bench designs does)")
    if args.what == "planners":
        return _bench_planners(args)
    if args.what == "suite":
        out = args.out or str(Path("benchmarks") / "results" / args.size)
        options = bench.SuiteOptions(
            max_chains=args.max_chains, devices=args.devices, object_name=args.object
        )
        res = bench.run_suite(args.size, out, options)
        print(f"wrote {', '.join(res['files'])} in {out}/ ({res['wall_s']:.0f} s)", file=sys.stderr)
        return 0
    rows = bench.run(
        args.what,
        batches=args.batch,
        json_lines=args.json,
        object_name=args.object,
        steps=args.steps,
    )
    if not args.json:
        print(bench.format_table(rows))
    return 0


def _bench_planners(args) -> int:
    """``atr-jax bench planners``: the three searches at equal budgets (a markdown table;
    with ``--out`` also planners.json and planners.png there)."""
    from atr_jax.bench import planners

    budgets = args.budgets or [400, 1600]
    if any(b < 2 for b in budgets):
        raise UsageError(f"--budgets: steps per chain must be >= 2, got {budgets}")
    chains = (args.batch or [16])[0]
    if chains < 1:
        raise UsageError(f"--batch: chains must be >= 1, got {chains}")
    rows = planners.bench_planners(
        budgets=budgets,
        n_chains=chains,
        object_name=args.object,
        log=lambda m: print(m, file=sys.stderr),
    )
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "planners.json").write_text(json.dumps(rows, indent=1))
        planners.write_figure(rows, out / "planners.png")
    print(json.dumps(rows) if args.json else planners.planners_table(rows))
    return 0


def _cmd_analyse(args) -> int:
    from atr_jax.util import fileio

    d = Path(args.dir)
    if not (d / "checkpoint.json").is_file():
        raise UsageError(f"analyse: no checkpoint.json in {str(d)!r} (not a finished atr-jax run)")
    lock = fileio.lock_dir(d)  # analyse writes into the folder: not while a run holds it
    try:
        return _analyse(args, d)
    finally:
        lock.release()


def _analyse(args, d: Path) -> int:
    from atr_jax.atr import checkpoint
    from atr_jax.reports import outputs
    from atr_jax.runs import driver

    if args.threshold is not None:  # checked before anything is read or written
        from atr_jax.atr import config

        config.threshold_setting(args.threshold, "--threshold", text_numbers=True)
    # verified like a resumed one; checkpoints from before the content hash are read too
    saved, state = checkpoint.read(d / "checkpoint.json", require_hash=False)
    if not checkpoint.has_marker(d) and state.stopped_because is None:
        raise UsageError(  # a folder of a version before the marker: its finished runs only
            f"analyse: {str(d)!r} is not marked as an atr-jax run's folder ({checkpoint.MARKER})"
            " and its checkpoint is of an unfinished run"
        )
    if (d / "report.json").is_file():
        from atr_jax.reports import report as report_lib

        try:
            report = json.loads((d / "report.json").read_text())
            report_lib.validate_report(report)
        except (ValueError, TypeError, KeyError, RecursionError) as e:
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise UsageError(f"analyse: {d / 'report.json'}: not a valid report ({msg})") from None
    else:  # a killed or still-running run: report what its checkpoint holds
        from atr_jax.atr import config

        report = driver.build_report(config.from_dict(saved), state)
        print(f"no report.json: partial report ({report['stopped_because']})")
    if args.threshold is not None:
        from atr_jax.reports import rethreshold

        result = rethreshold.reapply(report, state, args.threshold)
        md, _ = rethreshold.write(result, d)
        mc = result["minimum_complexity_iteration"]
        print(
            f"energy threshold {result['setting']} = {result['threshold']:.4g}: minimum-"
            f"complexity design {mc if mc is not None else 'none'}"
            + ("" if result["complete"] else " (lower bound)")
            + f"; wrote {md}"
        )
        return 0
    outputs.write(report, state, d)
    print(f"rebuilt reports and figures in {d}/")
    return 0


def _cmd_check(args) -> int:
    from atr_jax.atr import config
    from atr_jax.runs import preflight

    if args.preset not in config.PRESETS:
        raise UsageError(
            f"--preset: unknown preset {args.preset!r}; expected one of {config.PRESET_NAMES}"
        )
    if not 1 <= args.placements <= 100_000:
        raise UsageError(f"--placements: expected 1..100000, got {args.placements}")
    base = config.PRESETS[args.preset]
    cfg = config.load(args.config, base) if args.config else base
    result = preflight.check(cfg, args.placements)
    print(preflight.markdown(result))
    if result["errors"]:
        raise UsageError(result["errors"][0])
    png = Path(args.png)
    try:
        from atr_jax.model import hand_model
        from atr_jax.reports import render

        hand = hand_model.load(cfg.hand)
        geometry = None if hand.is_paper else hand
        backend = "mujoco" if render.gl_available() else "matplotlib"
        render.render_hand(hand.design, geometry, poses=("initial",), path=png, backend=backend)
        note = "" if backend == "mujoco" else " (matplotlib: no OpenGL back end, MUJOCO_GL)"
        print(f"\nhand at its initial posture: {png}{note}")
    except Exception as e:  # noqa: BLE001  (a picture is not worth failing the check for)
        first = (str(e).splitlines() or [""])[0]
        print(f"\nhand picture not drawn ({type(e).__name__}: {first})")
    if result["failing"]:
        name = result["failing"][0]
        raise UsageError(
            f"check: object {name!r}: no legal hand state in {args.placements} random "
            "placements (the hand overlaps the object or its obstacles everywhere: its size "
            "or units?)"
        )
    return 0


def _cmd_variants(args) -> int:
    from atr_jax.atr import variants

    dirs = [Path(d) for d in args.dirs]
    for d in dirs:
        if not (d / "checkpoint.json").is_file():
            raise UsageError(f"variants: no checkpoint.json in {str(d)!r} (not an atr-jax run)")
    md, _ = variants.write(variants.study(dirs), args.out)
    print(f"wrote {md} and variants.json")
    return 0


def _cmd_assets(args) -> int:
    from atr_jax.model import assets

    if args.check:
        stale = assets.check_assets(args.dir)
        for s in stale:
            print(f"stale: {s}")
        return 1 if stale else 0
    assets.write_assets(args.dir)
    print(f"wrote {args.dir}/")
    return 0


PRESET_CHOICES = ("smoke", "cpu", "paper")  # config.PRESET_NAMES (not imported: it imports JAX)
LOG_LEVELS = ("debug", "info", "warning", "error")  # console.LEVELS


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help``: each option's default where it has one and its help does not already say
    it (``None`` and off flags show none)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default in (None, False, argparse.SUPPRESS) or "default" in text:
            return text
        return super()._get_help_string(action)


def _preset_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--preset",
        default="cpu",
        metavar="{" + ",".join(PRESET_CHOICES) + "}",
        help="the settings to start from: smoke (two objects, under a minute), cpu (all eight "
        "objects, about a minute on a laptop CPU), paper (the paper's budgets, a GPU)",
    )
    p.add_argument(
        "--config", default=None, help="TOML (or JSON) file overriding the preset's settings"
    )


def _config_options(p: argparse.ArgumentParser, what: str, config_flags: bool) -> None:
    """The options ``run`` and ``sweep`` share: the config, devices, time limit, progress."""
    _preset_option(p)
    p.add_argument("--resume", action="store_true", help=f"continue a killed {what} in --out")
    if config_flags:
        _field_options(p)
    p.add_argument("--shard", action="store_true", help="shard chains over all local devices")
    p.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="SECONDS",
        help=f"pause the {what} at an iteration boundary before this much wall time is spent "
        f"(checkpointed; exit code {EXIT_PAUSED}; continue with --resume)",
    )
    p.add_argument(
        "--quiet",
        action="store_true",
        help="no progress bars or set-up lines (the log level becomes warning unless "
        "--log-level is given)",
    )


def _flag_dest(name: str) -> str:
    """The argparse attribute of setting ``name``'s own option (``hold.backend``: option
    ``--hold-backend``, attribute ``hold__backend``)."""
    return name.replace(".", "__")


def _field_options(p: argparse.ArgumentParser) -> None:
    """The options of the config fields that declare one (:data:`atr_jax.atr.config.FLAGS`); this
    imports the config module, and so JAX."""
    from atr_jax.atr import config

    for f in config.FLAGS:  # a field's own option, declared with the field
        p.add_argument(
            "--" + f.name.replace("_", "-").replace(".", "-"),
            dest=_flag_dest(f.name),
            type=None if f.metadata["choices"] else f.type,
            choices=f.metadata["choices"],
            default=None,
            help=f.metadata["flag"],
        )


def build_parser(config_flags: bool = True) -> argparse.ArgumentParser:
    """The command line; without ``config_flags`` the options of the config fields are left
    out (and JAX is not imported: the device flags and the Ctrl-C watcher come first)."""
    from atr_jax import __version__
    from atr_jax.util import console

    p = argparse.ArgumentParser(
        prog="atr-jax",
        description=console.plain(__doc__.split("\n\n")[0]),
        formatter_class=HelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"atr-jax {__version__}")
    p.add_argument(
        "--log-level",
        default=None,
        choices=LOG_LEVELS,
        help="what goes to stderr (default: info, one line per set-up stage and iteration; "
        "warning with --quiet)",
    )
    p.add_argument(
        "--log-file",
        default=None,
        metavar="PATH",
        help="also append the log, with dates and levels, to this file (at least info)",
    )
    p.add_argument(
        "--cpu-devices",
        type=int,
        default=None,
        help="force N host (CPU) devices, e.g. to test sharding without GPUs",
    )
    p.add_argument(
        "--platform", default=None, help="JAX platform (cpu, cuda); default: JAX's choice"
    )
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    def add(name, **kw):  # every command's --help: its summary, its options' defaults
        return sub.add_parser(name, description=kw["help"], formatter_class=HelpFormatter, **kw)

    r = add("run", help="run the ATR loop (default: the 'cpu' preset)")
    _config_options(r, "run", config_flags)
    r.add_argument(
        "--set",
        dest="set_one",
        action="append",
        metavar="NAME=VALUE",
        help="set a config field (repeatable; the values sweep --set takes)",
    )
    r.add_argument(
        "--seed",
        type=int,
        default=None,
        help="the run's PRNG seed (default: the preset's or config's, 0); the default output "
        "folder is named after it",
    )
    r.add_argument(
        "--objects", nargs="+", default=None, help="object names or mesh files (default: all eight)"
    )
    r.add_argument("--out", default=None, help="output directory (default runs/<preset>-seed<N>)")
    r.add_argument(
        "--distributed",
        action="store_true",
        help="multi-host: jax.distributed.initialize() first, shard over every process's "
        "devices; only process 0 writes (see README)",
    )
    r.add_argument(
        "--coordinator",
        default=None,
        metavar="HOST:PORT",
        help="with --distributed: process 0's address (default: auto-detect the cluster)",
    )
    r.add_argument("--num-processes", type=int, default=None, help="with --distributed")
    r.add_argument("--process-id", type=int, default=None, help="with --distributed: 0..N-1")
    r.set_defaults(fn=_cmd_run)
    w = add(
        "sweep",
        help="replicates and sweeps of whole runs: seeds x --set values, statistics over seeds",
    )
    w.add_argument("--seeds", required=True, help="e.g. 0-4 or 0,2,5")
    w.add_argument(
        "--set",
        action="append",
        metavar="NAME=V1,V2",
        help="sweep a config field over values (repeatable: the Cartesian product)",
    )
    _config_options(w, "sweep", config_flags)
    w.add_argument("--out", required=True, help="sweep folder (one subfolder per replicate)")
    w.add_argument(
        "--sequential",
        action="store_true",
        help="run the replicates one after another (default: one batched ATR loop where the "
        "replicates share the planning program's settings)",
    )
    w.set_defaults(fn=_cmd_sweep)
    s = add("show", help="render the hand or an object to a PNG")
    s.add_argument("what", help="hand | objects | an object name | a mesh file")
    s.add_argument("--out", required=True, help="PNG path")
    s.add_argument(
        "--backend",
        default="auto",
        choices=("auto", "mujoco", "matplotlib"),
        help="renderer (auto: MuJoCo where OpenGL works, else matplotlib)",
    )
    s.set_defaults(fn=_cmd_show)
    b = add("bench", help="kernel benchmarks (table, or --json lines)")
    b.add_argument(
        "what",
        choices=(
            "energy",
            "anneal",
            "quality",
            "autograsp",
            "hold",
            "all",
            "suite",
            "designs",
            "planners",
        ),
    )
    b.add_argument("run_dir", nargs="?", default=None, help="bench designs: a run folder")
    b.add_argument(
        "--iterations",
        default=None,
        help="bench designs: the run's designs to re-plan in one process, e.g. 0,5",
    )
    b.add_argument("--batch", type=int, nargs="+", default=None, help="batch sizes")
    b.add_argument("--steps", type=int, default=None, help="annealing steps (bench anneal)")
    b.add_argument(
        "--budgets", type=int, nargs="+", default=None, help="bench planners: steps per chain"
    )
    b.add_argument(
        "--repeats", type=int, default=2, help="bench designs: interleaved rounds (least kept)"
    )
    b.add_argument("--object", default="two_liter_bottle", help="the object benchmarked")
    b.add_argument("--json", action="store_true", help="one JSON object per line")
    b.add_argument("--size", default="cpu", choices=("tiny", "cpu", "gpu"), help="bench suite")
    b.add_argument("--out", default=None, help="bench suite: folder (benchmarks/results/<size>)")
    b.add_argument("--max-chains", type=int, default=None, help="bench suite: chain sweep cap")
    b.add_argument("--devices", type=int, default=None, help="bench suite: device sweep cap")
    b.set_defaults(fn=_cmd_bench)
    a = add("analyse", help="(re)build reports, PCA and figures of a finished run")
    a.add_argument(
        "dir",
        metavar="DIR",
        help="a run folder (its checkpoint.json; a killed run's too): rebuilds report.md/json, "
        "the tables, the PCA and the figures there",
    )
    a.add_argument(
        "--threshold",
        default=None,
        metavar="X|quantile:Q",
        help="re-apply the stopping rule at this energy threshold to the recorded energies "
        "(no re-planning) and write rethreshold_<X>.md/.json beside the run's tables",
    )
    a.set_defaults(fn=_cmd_analyse)
    c = add("check", help="can this hand and these objects be planned with? (before a long run)")
    _preset_option(c)
    c.add_argument(
        "--placements",
        type=int,
        default=256,
        help="random states of the search space tried per object",
    )
    c.add_argument(
        "--png", default="check_hand.png", help="where to draw the hand at its initial posture"
    )
    c.set_defaults(fn=_cmd_check)
    v = add(
        "variants",
        help="the first demotion of recorded runs under modelling variants (solution, utility)",
    )
    v.add_argument("dirs", nargs="+", help="run folders (e.g. one per seed)")
    v.add_argument("--out", required=True, help="folder for variants.md and variants.json")
    v.set_defaults(fn=_cmd_variants)
    s2 = add("assets", help="regenerate (or --check) the committed assets/")
    s2.add_argument("--dir", default="assets", help="the assets folder")
    s2.add_argument("--check", action="store_true", help="exit 1 naming each stale file")
    s2.set_defaults(fn=_cmd_assets)
    return p


def _interrupted_line(args, argv: list[str], word: str = "interrupted") -> str:
    """The one line Ctrl-C (or SIGTERM, SIGHUP: ``word``) prints: where ``run`` stopped and
    the command that continues it."""
    driver = sys.modules.get(
        "atr_jax.runs.driver"
    )  # no import here: this runs on the watcher thread
    status = dict(driver.STATUS) if driver is not None else {"stage": "starting", "done": 0}
    out = getattr(args, "out_resolved", None)
    if status.get("out") is None:
        status["stage"] = "start-up (before the run)"
    done = int(status.get("done") or 0)
    kept = (  # the run's folder (a sweep's replicate folder)
        f"{status.get('out') or out}/checkpoint.json holds iterations 0-{done - 1}"
        if done
        else "no iteration was complete"
    )
    if out is None:
        return f"atr-jax: {word} during {status['stage']}; nothing was written"
    cont = list(argv)
    if "--resume" not in cont:
        cont.append("--resume")
    if args.out is None:
        cont += ["--out", str(out)]
    return f"atr-jax: {word} during {status['stage']}; {kept}; continue with: " + shlex.join(
        ["atr-jax", *cont]
    )


def _catch_ctrl_c(args, argv: list[str]):
    """Ctrl-C, SIGTERM and SIGHUP for ``run`` (:data:`STOP_SIGNALS`): they are blocked in this
    (main) thread and so in every thread made after (JAX's and XLA's), and one watcher thread
    waits for them; on one it prints :func:`_interrupted_line` and ends the process with
    ``os._exit(128 + signal)`` at once (130, 143, 129). No KeyboardInterrupt is ever raised
    inside JAX tracing or XLA's compiler (which crashed), and every file is written
    atomically, so the checkpoint stays whole and the run resumes. Returns the function that
    undoes it (None where it cannot be set up: not the main thread). A suspended and
    continued run (SIGSTOP/SIGCONT) goes on."""
    if threading.current_thread() is not threading.main_thread():
        return None
    signals = set(STOP_SIGNALS)
    signal.pthread_sigmask(signal.SIG_BLOCK, signals)
    stop = threading.Event()

    def watch():
        while not stop.is_set():
            got = signal.sigtimedwait(signals, 0.2)
            # CPython returns an uninitialised siginfo, not None, when the wait is interrupted
            # (EINTR) past its deadline, e.g. by SIGSTOP/SIGCONT (Ctrl-Z then fg, a batch
            # system's suspend): only a real stop signal ends the run
            if got is not None and got.si_signo in STOP_SIGNALS:
                try:
                    line = _interrupted_line(args, argv, STOP_SIGNALS[got.si_signo])
                except Exception:  # never fail to exit
                    line = f"atr-jax: {STOP_SIGNALS[got.si_signo]}"
                os.write(2, ("\n" + line + "\n").encode())
                os._exit(128 + got.si_signo)

    t = threading.Thread(target=watch, name="atr-jax-ctrl-c", daemon=True)
    t.start()

    def undo():
        stop.set()
        t.join()
        signal.pthread_sigmask(signal.SIG_UNBLOCK, signals)

    return undo


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    started = time.perf_counter()
    # first without the config fields' options, which import JAX: the device flags must be set
    # and the Ctrl-C watcher started before it is; then the whole command line, into the same
    # namespace (help shows every option)
    help_asked = any(a in ("-h", "--help") for a in argv)
    args = None if help_asked else build_parser(config_flags=False).parse_known_args(argv)[0]
    undo = None
    undo_log = None
    try:
        if args is not None:
            _set_device_flags(args)
            # the stop signals are blocked before any import that starts threads (numpy's BLAS)
            undo = _catch_ctrl_c(args, argv) if args.fn in (_cmd_run, _cmd_sweep) else None
        args = build_parser().parse_args(argv, namespace=args)
        args.started = started
        if help_asked:
            _set_device_flags(args)
        from atr_jax.reports import mjcf
        from atr_jax.util import console

        level = args.log_level or ("warning" if getattr(args, "quiet", False) else "info")
        undo_log = console.configure(level, args.log_file)
        mjcf.no_log_file()
        return args.fn(args)
    except (UsageError, ValueError, OSError) as e:
        if isinstance(e, OSError) and e.filename is not None:
            msg = f"{e.filename}: {e.strerror or e}"  # e.g. a file that cannot be written
        else:
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"atr-jax: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C where the watcher could not be set up
        print(_interrupted_line(args, argv), file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if undo is not None:
            undo()
        if undo_log is not None:
            undo_log()


if __name__ == "__main__":
    sys.exit(main())
