"""The ``daft-rl`` command line: one sub-command per pipeline stage.

Bad usage (an unknown env id, an impossible layout, a missing or damaged dataset, a file that would
be overwritten) prints one line naming the problem and exits with code 2, without a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

if "torch" not in sys.modules:
    # Same seed, same numbers on any x86 CPU with AVX2: torch picks its kernels (AVX2 or AVX-512), MKL
    # and oneDNN their code paths by the processor, and they round differently (weights 1e-8 apart after
    # a few tiny-profile steps, enough for PPO to end elsewhere). Pinned before torch loads, for the
    # command and the workers it spawns; a user's own setting wins (docs/architecture.md).
    for key, value in (("ATEN_CPU_CAPABILITY", "avx2"), ("MKL_CBWR", "AVX2"), ("ONEDNN_MAX_CPU_ISA", "AVX2")):
        os.environ.setdefault(key, value)

from envs.errors import DaftError  # after the kernels are pinned


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {v}")
    return v


SUBPARSERS: dict[str, argparse.ArgumentParser] = {}


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """The options every stage shares: which config, which profile, which run directory, overrides."""
    p.add_argument("--config", metavar="FILE", help="benchmark config, e.g. configs/push_switch.yaml")
    p.add_argument(
        "--profile",
        metavar="NAME",
        help="profile(s) overlaid on the config's defaults, left to right: tiny, cpu, paper, paper,tiny",
    )
    p.add_argument("--run-dir", metavar="DIR", help="run directory (default: runs/BENCHMARK-PROFILE)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config field, e.g. --set collect.datasets.single.episodes=40 (repeatable)",
    )


def build_parser() -> argparse.ArgumentParser:
    from envs.datasets import POLICIES
    from envs.registry import ENV_IDS

    parser = argparse.ArgumentParser(prog="daft-rl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    c = SUBPARSERS["collect"] = sub.add_parser(
        "collect",
        help="collect trajectory datasets: those of a config into a run directory, or one with --env/--out",
        description="Either `--config FILE [--profile P] [--run-dir DIR] [--set key=value …]`, collecting every "
        "dataset the config names into DIR/data/, or `--env ID --episodes N --out FILE` for one dataset.",
    )
    _add_run_options(c)
    c.add_argument("--env", metavar="ID", help=f"env id, one of: {', '.join(ENV_IDS)}")
    c.add_argument("--episodes", type=_positive_int, metavar="N")
    c.add_argument(
        "--policy",
        choices=POLICIES,
        default="random",
        help="noisy: the scripted expert with random actions and noise mixed in",
    )
    c.add_argument("--out", metavar="PATH", help="HDF5 file to write")
    c.add_argument("--seed", type=_non_negative_int, default=0, help="episode e is reset with seed + e")
    c.add_argument(
        "--obs-mode",
        choices=("symbolic", "pixels"),
        default="symbolic",
        help="pixels also stores frames and instance masks",
    )
    c.add_argument("--image-size", type=_positive_int, default=64)
    c.add_argument("--boxes", type=_non_negative_int, help="number of boxes (daft/PushSwitch-v2)")
    c.add_argument("--switches", type=_non_negative_int, help="number of switches (daft/PushSwitch-v2)")
    c.add_argument(
        "--latents",
        choices=("train", "test", "test-extrapolate", "test-interpolate"),
        help="latent parameter set (overrides the id's)",
    )
    c.add_argument("--max-steps", type=_positive_int, help="episode length (overrides the env's)")
    c.add_argument("--overwrite", action="store_true", help="replace existing datasets")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")

    from pipelines.config import MODEL_STAGES, VARIANTS

    m = SUBPARSERS["model"] = sub.add_parser(
        "model",
        help="learn the world model (DAFT Steps 1, 2.1, 2.2, end to end, baselines) and measure it",
        description="Trains what --stage asks for on the run directory's datasets (collecting missing ones), "
        "skipping complete steps and resuming interrupted ones, then prints graph recovery, binding and edge "
        "accuracy, θ R² and one-step errors, and writes metrics JSON and graph heatmaps.",
    )
    _add_run_options(m)
    m.add_argument(
        "--stage",
        choices=MODEL_STAGES,
        default="all",
        help="1, 2.1, 2.2 (each after the one before), all (DAFT + baselines), e2e, baselines",
    )
    m.add_argument("--variant", choices=sorted(VARIANTS), help="an ablation of Fig. A3")
    m.add_argument("--no-progress", action="store_true", help="no progress bars")

    dz = SUBPARSERS["datasize"] = sub.add_parser(
        "datasize",
        help="Fig. A4: DAFT trained on shares of the data; nSHD, θ R² and edge AUC against data size",
        description="Trains DAFT's steps afresh on each share of the run directory's training episodes "
        "(RUN_DIR/datasize/pNNN/, the same held-out episodes), measures each as `daft-rl model` does, and "
        "writes RUN_DIR/metrics/datasize.json and RUN_DIR/figures/data_size.png.",
    )
    _add_run_options(dz)
    dz.add_argument(
        "--fractions", type=float, nargs="+", default=[0.1, 0.25, 0.5, 1.0], help="shares of the training episodes"
    )
    dz.add_argument("--no-progress", action="store_true", help="no progress bars")

    pre = SUBPARSERS["pretrain"] = sub.add_parser(
        "pretrain",
        help="pretrain the perception encoder (Slot Attention or AIR) and measure FG-ARI, classes, counts, tracks",
        description="Trains the encoder on the run directory's pixel datasets (collecting missing ones), skipping a "
        "complete training and resuming an interrupted one, then prints FG-ARI, class and count accuracy, track "
        "consistency and reconstruction MSE on the test frames, and writes metrics JSON and figures.",
    )
    _add_run_options(pre)
    pre.add_argument(
        "--encoder", choices=("sa", "air"), default="sa", help="sa: Slot Attention; air: Attend-Infer-Repeat"
    )
    pre.add_argument("--no-progress", action="store_true", help="no progress bars")

    stages = {
        "policy": "learn a policy per method and seed in imagination (PPO) — or nothing to learn for MPC",
        "adapt": "Step 4: in every test split, infer θ and the interaction graph from a few trajectories",
        "evaluate": "success rates of every method in every split, after adaptation",
        "report": "the results table (markdown, CSV) and figures from the evaluation",
        "encode": "pixels: each task's datasets as frames, encoded into object tracks by the encoders (SA, AIR)",
        "run": "the whole pipeline: collect → model → policy → adapt → evaluate → report",
    }
    from pipelines.run import RUN_STAGES

    for name, text in stages.items():
        description = text[0].upper() + text[1:] + "; first every stage it needs that is incomplete (pipelines/run.py)."
        p = SUBPARSERS[name] = sub.add_parser(name, help=text, description=description)
        _add_run_options(p)
        p.add_argument("--no-progress", action="store_true", help="no progress bars")
        if name == "run":
            p.add_argument(
                "--until",
                choices=(*RUN_STAGES, "pretrain", "encode"),
                default="report",
                help="stop after this stage (pretrain and encode: pixel runs)",
            )
        p.add_argument(
            "--obs",
            choices=("symbolic", "pixels"),
            default=None,
            help="what the world models and policies read: the envs' object batches (symbolic, the default), or "
            "object tracks that SA / AIR encode from frames (pixels: RUN_DIR/TASK/ENC/)",
        )
        p.add_argument(
            "--encoder", choices=("sa", "air"), default=None, help="pixels: this encoder only (else encode.encoders)"
        )

    SUBPARSERS["envs"] = sub.add_parser("envs", help="list the registered env ids and their splits")

    ds = SUBPARSERS["dataset"] = sub.add_parser(
        "dataset",
        help="write your own trajectories (arrays in an .npz, a spec in JSON) as a dataset the models train on",
        description="The .npz holds `attrs [E, S, M, D]` and `cls [E, M]` (or [M]), and optionally `present`, "
        "`actions`, `agent`, `rewards`, `latents`, `lengths` (envs/datasets.py: write_dataset); the spec is "
        "EnvSpec's JSON (EnvSpec.to_json). A spec without an agent or actions works: the models then "
        "predict how the objects move on their own and with each other.",
    )
    ds.add_argument("--arrays", required=True, metavar="FILE.npz")
    ds.add_argument("--spec", required=True, metavar="SPEC.json")
    ds.add_argument("--out", required=True, metavar="PATH", help="HDF5 file to write (e.g. RUN_DIR/data/NAME.h5)")
    ds.add_argument("--overwrite", action="store_true", help="replace an existing file")

    cf = SUBPARSERS["config"] = sub.add_parser(
        "config",
        help="print the resolved config, or with --diff only where it differs from another profile",
        description="Loads and checks the config as every stage does and prints it as YAML; `--diff paper` "
        "prints instead each field whose value differs from the same config under that profile (the paper's "
        "settings: `--diff paper`; the defaults alone: `--diff defaults`).",
    )
    _add_run_options(cf)
    cf.add_argument("--diff", metavar="PROFILE", help="compare with this profile (or `defaults`, no profile)")
    return parser


def _collect(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    from envs.datasets import collect

    direct = [
        f"--{k.replace('_', '-')}"
        for k in ("env", "episodes", "out", "boxes", "switches", "latents", "max_steps")
        if getattr(args, k) is not None
    ]
    if args.config is not None:
        if direct:
            parser.error(f"{', '.join(direct)} cannot be combined with --config")
        from pipelines.collect import run_collect
        from pipelines.config import for_task, save_config

        cfg, run_dir = _load(args)
        summaries = []
        if cfg.tasks:  # each task's datasets in RUN_DIR/TASK/data, the task-free frames in RUN_DIR/data
            for t in cfg.tasks:
                summaries += run_collect(for_task(cfg, t), run_dir / t, args.overwrite, not args.no_progress)
        summaries += run_collect(cfg, run_dir, overwrite=args.overwrite, progress=not args.no_progress)
        save_config(cfg, run_dir / "config.yaml")  # what the data in the run directory was made with
        print_summaries(summaries, title=f"datasets in {run_dir / 'data'}")
        return
    missing = [o for o in ("--env", "--episodes", "--out") if getattr(args, o[2:]) is None]
    if missing:
        parser.error(f"give --config FILE, or {' '.join(missing)} for a single dataset")
    kwargs: dict = {"obs_mode": args.obs_mode}
    if args.obs_mode == "pixels":
        kwargs["image_size"] = args.image_size
    for key, value in (
        ("n_boxes", args.boxes),
        ("n_switches", args.switches),
        ("latents", args.latents),
        ("max_steps", args.max_steps),
    ):
        if value is not None:
            kwargs[key] = value
    summary = collect(
        args.env,
        args.episodes,
        args.out,
        policy=args.policy,
        seed=args.seed,
        overwrite=args.overwrite,
        env_kwargs=kwargs,
        progress=not args.no_progress,
    )
    print_summaries([summary], title=f"dataset written: {summary.path}")


def _load(args: argparse.Namespace):
    """Load and validate the config before any work, and record the resolved config in the run directory."""
    from pathlib import Path

    from pipelines.config import load_config

    overrides = list(args.set or [])
    if getattr(args, "obs", None) or getattr(args, "command", None) == "encode":
        overrides.append(f"obs={getattr(args, 'obs', None) or 'pixels'}")
    if getattr(args, "encoder", None) and getattr(args, "command", None) != "pretrain":
        overrides.append(f"encode.encoders=[{args.encoder}]")
    cfg = load_config(args.config, args.profile, overrides)
    profile = (args.profile or "defaults").replace(",", "+")
    run_dir = Path(args.run_dir or f"runs/{cfg.benchmark}-{profile}")
    return cfg, run_dir


def print_summaries(summaries: Sequence, title: str) -> None:
    """One column per dataset, one row per figure: narrow enough for an 80-column terminal."""
    from rich.console import Console
    from rich.table import Table

    rows = {
        "file": lambda s: s.path.name,
        "env": lambda s: s.env_id,
        "split": lambda s: s.split,
        "observations": lambda s: s.obs_mode,
        "episodes": lambda s: str(s.episodes),
        "steps": lambda s: str(s.steps),
        "objects": lambda s: str(s.objects),
        "success rate": lambda s: f"{s.success_rate:.2f}",
        "mean return": lambda s: f"{s.mean_return:.2f}",
        "steps with gripper contact": lambda s: f"{s.contact_rate:.1%}",
        "steps with object contact": lambda s: f"{s.object_contact_rate:.1%}",
        "size": lambda s: f"{s.bytes / 1e6:.2f} MB",
        "time": lambda s: f"{s.seconds:.1f} s" if s.seconds else "complete, skipped",
    }
    table = Table(title=title)
    table.add_column("")
    for s in summaries:
        table.add_column(s.path.stem, overflow="fold")
    for name, get in rows.items():
        table.add_row(name, *(get(s) for s in summaries))
    Console().print(table)


def _envs(_: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    from rich.console import Console
    from rich.table import Table

    from envs.registry import ENV_IDS, make

    table = Table(title="registered environments")
    for col in ("id", "split", "objects", "episode length"):
        table.add_column(col)
    for env_id in ENV_IDS:
        env = make(env_id)
        task = env.unwrapped.task
        table.add_row(env_id, task.split, str(task.n_objects), str(task.max_steps))
        env.close()
    Console().print(table)


def _model(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    from pipelines.config import ConfigError, save_config
    from pipelines.model import run_model
    from pipelines.run import run_stages

    if args.config is None:
        parser.error("--config FILE is required")
    cfg, run_dir = _load(args)
    if cfg.model is None:
        raise ConfigError("the config has no 'model' section")
    from pipelines.config import for_task

    save_config(cfg, run_dir / "config.yaml")
    # one model stage per task of a config of several (RUN_DIR/TASK/), else the config's own
    for sub, where in [(for_task(cfg, t), run_dir / t) for t in cfg.tasks] or [(cfg, run_dir)]:
        run_stages(sub, where, "collect", progress=not args.no_progress)  # what the model stage reads
        metrics = run_model(sub, where, stage=args.stage, variant=args.variant, progress=not args.no_progress)
        print_model_metrics(metrics)


def _datasize(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    from rich.console import Console
    from rich.table import Table

    from pipelines.config import save_config
    from pipelines.datasize import r2_names, run_datasize

    if args.config is None:
        parser.error("--config FILE is required")
    cfg, run_dir = _load(args)
    save_config(cfg, run_dir / "config.yaml")
    out = run_datasize(cfg, run_dir, tuple(args.fractions), progress=not args.no_progress)
    table = Table(title="Fig. A4: DAFT against data size")
    rows = out["fractions"]
    table.add_column("share of the training data")
    for r in rows:  # one column per share: narrow enough for an 80-column terminal
        table.add_column(f"{100 * r['fraction']:.0f} %", justify="right")
    fmt = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
    table.add_row("nSHD, class template graphs", *(fmt(r["nshd_template"]) for r in rows))
    table.add_row("nSHD, interaction patterns", *(fmt(r["nshd_patterns"]) for r in rows))
    for n in r2_names(rows):
        table.add_row(f"θ R² ({n})", *(fmt(r["latent_r2"].get(n)) for r in rows))
    table.add_row("interaction edge AUC", *(fmt(r["edge_auc"]) for r in rows))
    table.add_row("one-step error", *(fmt(r["one_step_error"]) for r in rows))
    Console().print(table)
    print(f"figure: {out['figure']}\nmetrics: {out['path']}")


def print_model_metrics(metrics: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    title = "world model" + (f" — variant {metrics['variant']}" if metrics.get("variant") else "")
    table = Table(title=title)
    table.add_column("measure")
    table.add_column("value", justify="right")
    for name, g in metrics.get("graphs", {}).items():
        table.add_row(f"nSHD {name}", f"{g['nshd']:.3f}  ({g['wrong']} of {g['edges']} edges wrong)")
    for name, r in metrics.get("action_reach", {}).items():
        table.add_row(f"action reach {name}", f"{r:.3f} (env units)")
    if "binding_accuracy" in metrics:
        table.add_row("action binding accuracy (contact steps)", f"{metrics['binding_accuracy']:.3f}")
    if "edge_accuracy" in metrics:
        table.add_row(
            "interaction edge accuracy",
            f"{metrics['edge_accuracy']:.3f}  (always 'no edge': {metrics['edge_base_rate']:.3f})",
        )
        table.add_row("interaction edge AUC (contacts ranked above the rest)", f"{metrics['edge_auc']:.3f}")
    for k, v in metrics.get("latent_r2", {}).items():
        table.add_row(f"θ linear-probe R² ({k})", f"{v:.3f}")
    for k, v in metrics.get("one_step_error", {}).items():
        table.add_row(f"one-step error: {k}", f"{v:.4f}")
    for k, v in metrics.get("rollout_error", {}).items():
        table.add_row(f"open-loop error over a window: {k}", f"state {v['state']:.3f} σ, return {v['return']:.3f}")
    if "figure" in metrics:
        table.add_row("graph heatmaps", metrics["figure"])
    table.add_row("metrics", metrics["path"])
    Console().print(table)


def _pretrain(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    from pipelines.config import ConfigError, save_config
    from pipelines.pretrain import run_pretrain
    from pipelines.run import run_stages

    if args.config is None:
        parser.error("--config FILE is required")
    cfg, run_dir = _load(args)
    if cfg.pretrain is None:
        raise ConfigError("the config has no 'pretrain' section")
    from pipelines.config import pretrain_only, without_tasks

    # the encoders learn from the task-free frames
    cfg = without_tasks(cfg) if cfg.tasks else pretrain_only(cfg)
    run_stages(cfg, run_dir, "collect", progress=not args.no_progress)  # the frames it reads
    metrics = run_pretrain(cfg, run_dir, encoder=args.encoder, progress=not args.no_progress)
    save_config(cfg, run_dir / "config.yaml")
    print_pretrain_metrics(metrics)


def print_pretrain_metrics(metrics: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    title = f"perception encoder {metrics.get('encoder', '')}" + (
        " (complete, skipped)" if metrics.get("skipped") else ""
    )
    table = Table(title=title)
    table.add_column("measure (test frames)")
    table.add_column("value", justify="right")
    rows = [
        ("fg_ari", "FG-ARI"),
        ("mse", "reconstruction MSE"),
        ("class_accuracy", "class accuracy (every slot)"),
        ("class_accuracy_matched", "class accuracy (slots matched to objects)"),
        ("count_accuracy", "count accuracy"),
        ("count_error_mean", "count error (mean of predicted − true)"),
        ("track_consistency", "track consistency (slots carried over)"),
        ("track_consistency_without_carry", "track consistency (fresh slots every frame)"),
        ("track_consistency_without_matching", "track consistency (AIR's step order, unmatched)"),
    ]
    if metrics.get("encoder") == "air":
        rows = [
            (k, "track consistency (steps matched across frames)" if k == "track_consistency" else n) for k, n in rows
        ]
    for key, name in rows:
        if key in metrics:
            table.add_row(name, f"{metrics[key]:.4f}" if key == "mse" else f"{metrics[key]:.3f}")
    table.add_row("frames measured", f"{metrics.get('frames')} ({metrics.get('episodes')} episodes)")
    for p in metrics.get("figures", []):
        table.add_row("figure", p)
    table.add_row("metrics", metrics.get("path", ""))
    Console().print(table)


def _stage(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    """policy, adapt, evaluate, report, run: each on a run directory, skipping what is complete."""
    from rich.console import Console

    if args.config is None:
        parser.error("--config FILE is required")
    cfg, run_dir = _load(args)
    progress = not args.no_progress
    console = Console()
    if args.command == "run":
        from pipelines.report import print_report
        from pipelines.run import run_all

        out = run_all(cfg, run_dir, until=args.until, progress=progress)
        if "report" in out:
            from pipelines.report import print_tasks_report

            (print_tasks_report if cfg.tasks else print_report)(out["report"])
        times = ", ".join(f"{k} {v:.0f} s" for k, v in out["seconds"].items())
        console.print(f"run directory: {run_dir}  ({times})")
        return
    from pipelines.run import run_stages

    # the stage and whatever it needs that is not complete yet (pipelines/run.py orders them)
    result = run_stages(cfg, run_dir, args.command, progress)
    if cfg.tasks or cfg.obs == "pixels":  # sub-runs per task (and encoder): pipelines/run.py
        if "report" in result:
            from pipelines.report import print_report, print_tasks_report

            (print_tasks_report if cfg.tasks else print_report)(result["report"])
        elif cfg.tasks:
            console.print(f"{args.command}: done for {', '.join(cfg.tasks)} in {run_dir}/TASK/")
        else:
            console.print(f"{args.command}: done for {', '.join(cfg.encode.encoders)} in {run_dir}/ENC/")
        return
    out = result[args.command]
    if args.command == "policy":
        console.print(f"policies in {run_dir / 'policies'}: {', '.join(out) or out}")
    elif args.command == "adapt":
        console.print(f"adapted {len(out)} new environments; results in {run_dir / 'adapt'}")
    elif args.command == "evaluate":
        console.print(f"success rates in {run_dir / 'metrics' / 'evaluate.json'}; `daft-rl report` prints the table")
    else:
        from pipelines.report import print_report

        print_report(out)


def _config(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    """The resolved config as YAML, or a table of the fields where it differs from another profile."""
    import yaml
    from rich.console import Console
    from rich.table import Table

    from pipelines.config import config_diff, load_config, to_dict

    if args.config is None:
        parser.error("--config FILE is required")
    cfg = load_config(args.config, args.profile, args.set)
    if args.diff is None:
        print(yaml.safe_dump(to_dict(cfg), sort_keys=False), end="")
        return
    other = load_config(args.config, None if args.diff == "defaults" else args.diff, args.set)
    rows = config_diff(cfg, other)
    this = args.profile or "defaults"
    table = Table(title=f"{args.config}: {this} against {args.diff} ({len(rows)} fields differ)")
    for col in ("field", this, args.diff):
        table.add_column(col, overflow="fold")
    for key, a, b in rows:
        table.add_row(key, repr(a), repr(b))
    Console().print(table)


def _dataset(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    import numpy as np

    from envs.datasets import DatasetError, write_dataset
    from envs.spec import EnvSpec

    for flag, path in (("--arrays", args.arrays), ("--spec", args.spec)):
        if not Path(path).exists():
            raise DatasetError(f"{flag}: no file at {path}")
    try:
        spec = EnvSpec.from_json(Path(args.spec).read_text())
    except (ValueError, KeyError, TypeError) as e:
        raise DatasetError(f"--spec: {args.spec} is not an EnvSpec's JSON: {e}") from e
    known = ("attrs", "cls", "present", "actions", "agent", "rewards", "latents", "lengths")
    with np.load(args.arrays) as z:
        extra = sorted(set(z.files) - set(known))
        if extra:
            raise DatasetError(f"--arrays: {args.arrays} holds arrays this command does not know: {extra}")
        for need in ("attrs", "cls"):
            if need not in z.files:
                raise DatasetError(f"--arrays: {args.arrays} has no {need!r} array")
        arrays = {k: z[k] for k in z.files}
    s = write_dataset(args.out, spec, overwrite=args.overwrite, source=Path(args.arrays).stem, **arrays)
    print(f"{s.path}: {s.episodes} episodes, {s.steps} steps, {s.objects} objects of spec {spec.name!r}")


COMMANDS = {
    "dataset": _dataset,
    "config": _config,
    "collect": _collect,
    "model": _model,
    "datasize": _datasize,
    "pretrain": _pretrain,
    "envs": _envs,
    **dict.fromkeys(("policy", "adapt", "evaluate", "report", "run", "encode"), _stage),
}


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        COMMANDS[args.command](args, SUBPARSERS[args.command])
    except DaftError as e:
        print(f"daft-rl {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"daft-rl {args.command}: interrupted; finished work is kept, run the same command to resume",
            file=sys.stderr,
        )
        return 130
    return 0


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())


if __name__ == "__main__":
    run()
