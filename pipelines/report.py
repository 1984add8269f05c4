"""The report stage: the appendix's tables (methods × splits, success mean ± std over seeds) and figures.

RUN_DIR/report.md, RUN_DIR/report.csv    the table
RUN_DIR/figures/success.png              success bars per split and method
RUN_DIR/figures/curves.png               learning curves: imagined reward and real-env success
RUN_DIR/figures/graphs.png               learned graphs beside the true ones (from the model stage)
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from envs.errors import DaftError
from pipelines.config import Config


def _cell(v: dict[str, float], key: str = "", digits: int = 3) -> str:
    """Mean ± std over seeds; with one seed the mean alone, since no spread was measured."""
    mean, std = v[f"{key}mean"], v[f"{key}std"]
    return f"{mean:.{digits}f}" if v["seeds"] < 2 else f"{mean:.{digits}f} ± {std:.{digits}f}"


def run_report(cfg: Config, run_dir: Path) -> dict[str, Any]:
    """Write the table and figures from ``metrics/evaluate.json``; returns the table."""
    run_dir = Path(run_dir)
    src = run_dir / "metrics" / "evaluate.json"
    if not src.exists():
        raise DaftError(f"no evaluation results at {src}; run `daft-rl evaluate` first")
    evaluated = json.loads(src.read_text())
    table: dict[str, dict[str, dict[str, float]]] = evaluated["table"]
    splits = list(next(iter(table.values())))
    seeds = next(iter(next(iter(table.values())).values()))["seeds"]
    over = "one policy seed" if seeds < 2 else f"mean ± std over {seeds} policy seeds"
    title = f"Success rate on {cfg.benchmark}, {over}"
    sparse = cfg.model is not None and cfg.model.outcome is not None  # a sparse task: 1 on success
    what = (
        "sparse reward: 1 on success"
        if sparse
        else "dense reward summed over steps: minus the goal distances (Stacking: + 1 per block in place)"
    )
    horizons = _horizons_table(cfg, evaluated.get("horizons", {}))
    _write_tables(run_dir, title, table, splits, what, horizons + steps_lines(run_dir, list(table)))
    figures = [_success_figure(table, splits, run_dir / "figures" / "success.png", title)]
    curves = _curves_figure(cfg, run_dir, run_dir / "figures" / "curves.png")
    if curves is not None:
        figures.append(curves)
    episodes = episodes_figure(cfg, run_dir, run_dir / "figures" / "episodes.png")
    if episodes is not None:
        figures.append(episodes)
    return _written(title, table, splits, run_dir, figures)


def _write_tables(
    run_dir: Path, title: str, table: dict[str, Any], splits: list[str], what: str, more: list[str]
) -> None:
    """``report.md`` (success, then mean return, then ``more``) and ``report.csv``: settings down, methods
    across, as the appendix's tables (A3, A8), one table per learner (PPO and MPC's methods, then the
    goal-conditioned learner's ``METHOD@her``); a method without a setting's cell shows "–"."""
    lines = [f"# {title}"]
    for heading, methods in learner_groups(list(table)):
        head = ["| setting | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
        lines += ["", *([heading, ""] if heading else []), *head]
        for sp in splits:
            cells = (_cell(table[m][sp]) if sp in table[m] else "–" for m in methods)
            lines.append(f"| {sp} | " + " | ".join(cells) + " |")
        # the return shows what success hides: whether a policy moves objects toward their goals at all
        # (evaluations written before returns were aggregated have none: the table is then left out)
        if all("return_mean" in table[m][sp] for m in methods for sp in splits if sp in table[m]):
            lines += ["", f"Mean episode return ({what})", "", *head]
            for sp in splits:
                cells = (_cell(table[m][sp], "return_", 1) if sp in table[m] else "–" for m in methods)
                lines.append(f"| {sp} | " + " | ".join(cells) + " |")
    (run_dir / "report.md").write_text("\n".join(lines + more) + "\n")
    with open(run_dir / "report.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "split", "success_mean", "success_std", "return_mean", "return_std", "seeds"])
        for method, row in table.items():
            for sp in (sp for sp in splits if sp in row):
                r = {"return_mean": float("nan"), "return_std": float("nan"), **row[sp]}
                spread = r["seeds"] > 1
                w.writerow(
                    [
                        method,
                        sp,
                        f"{r['mean']:.4f}",
                        f"{r['std']:.4f}" if spread else "",
                        f"{r['return_mean']:.2f}",
                        f"{r['return_std']:.2f}" if spread else "",
                        r["seeds"],
                    ]
                )


def learner_groups(methods: list[str]) -> list[tuple[str, list[str]]]:
    """The methods of a table by controller: the planner over object-indexed options (``METHOD@options``)
    first where the run has it (with ``random`` beside it too), then the config's learner (PPO or MPC),
    then ``METHOD@her``, each under a heading of its own; a group without methods is left out."""
    from pipelines.policy import is_her, is_options

    planned = [m for m in methods if is_options(m)]
    floor = ["random"] if planned and "random" in methods else []  # every table with its floor
    groups = (
        [("Object-indexed options planned through each model (policy/options.py)", planned + floor)] if planned else []
    )
    own = "policy.learner (PPO in imagination, D.2.4; or CEM-MPC)" if planned else ""
    groups += [(own, [m for m in methods if not is_her(m) and not is_options(m)])]
    groups.append(
        ("Goal-conditioned learner (TD3 + HER over entity networks, policy/her.py)", [m for m in methods if is_her(m)])
    )
    return [(h, ms) for h, ms in groups if ms]


def steps_lines(run_dir: Path, methods: list[str]) -> list[str]:
    """The real env steps each method learned from: the run's datasets (every world model's, and the
    goal-conditioned learner's replayed trajectories), its own steps on the real env, and evaluation's."""
    s = _env_steps(run_dir)
    lines = ["", "## Real env steps", "", "Data: the run's datasets; learning: each policy's own steps on the real env"]
    lines += ["(model_free, model_free@her; imagination takes none); evaluation: the episodes of these tables.", ""]
    lines += ["| method | data | learning | evaluation |", "|---|---|---|---|"]
    for m in methods:
        lines.append(f"| {m} | {s['data']:,} | {s['learning'].get(m, 0):,} | {s['evaluation'].get(m, 0):,} |")
    return lines


def _written(title: str, table: dict, splits: list[str], run_dir: Path, figures: list[str]) -> dict[str, Any]:
    """What a report returns (``print_report`` reads it): the table and where it was written."""
    return {
        "title": title,
        "table": table,
        "splits": splits,
        "markdown": str(run_dir / "report.md"),
        "figures": figures,
    }


def _horizons_table(cfg: Config, horizons: dict[str, Any]) -> list[str]:
    """Table A9 (learner mpc): success per planning horizon, settings down, world-model methods across."""
    if not horizons:
        return []
    methods = list(horizons)
    main = f"H = {cfg.policy.cem.horizon}"
    lines = ["", "## Table A9: imagination, as the steps the planner imagines ahead", ""]
    lines += [f"{main} (the table above) scores one-step predictions from the real state only; a longer horizon"]
    lines += ["imagines that many pick-and-places ahead through the model before it acts.", ""]
    lines += ["| setting | horizon | " + " | ".join(methods) + " |", "|---" * (len(methods) + 2) + "|"]
    for h in horizons[methods[0]]:
        for sp in horizons[methods[0]][h]:
            lines.append(f"| {sp} | {h} | " + " | ".join(_cell(horizons[m][h][sp]) for m in methods) + " |")
    return lines


def run_pixels_report(cfg: Config, run_dir: Path) -> dict[str, Any]:
    """A pixel run of one benchmark without tasks (Stacking): each encoder's methods side by side, settings
    down (Table A10: SA against AIR), with what each encoder's tracks got right, in ``RUN_DIR/report.md``."""
    run_dir = Path(run_dir)
    table: dict[str, dict[str, dict[str, float]]] = {}
    for enc in cfg.encode.encoders:
        src = run_dir / enc / "metrics" / "evaluate.json"
        if not src.exists():
            raise DaftError(f"no evaluation results at {src}; run `daft-rl run --obs pixels` first")
        table.update({f"{m} ({enc})": v for m, v in json.loads(src.read_text())["table"].items()})
    methods, splits = list(table), list(next(iter(table.values())))
    seeds = next(iter(table[methods[0]].values()))["seeds"]
    over = "one policy seed" if seeds < 2 else f"mean ± std over {seeds} policy seeds"
    title = f"Success rate on {cfg.benchmark} from pixels (Table A10: SA and AIR), {over}"
    import h5py

    lines = ["", "## The encoders' tracks", "", "Test frames (`metrics/encode-ENC.json`) and the encoded datasets"]
    lines += ["(`ENC/data/*.h5`): rows against the objects they cover.", ""]
    lines += ["| encoder | count accuracy | position error | row consistency | goal error (datasets) |"]
    lines.append("|---|---|---|---|---|")
    for enc in cfg.encode.encoders:
        m = json.loads((run_dir / "metrics" / f"encode-{enc}.json").read_text())["test"]
        goal = []
        for f in sorted((run_dir / enc / "data").glob("*.h5")):
            with h5py.File(f, "r") as h:
                e = json.loads(h.attrs.get("encode_metrics", "{}"))
            if "goal_error" in e:
                goal.append(f"{f.stem} {e['goal_error']:.3f}")
        lines.append(
            f"| {enc} | {m['count_accuracy']:.3f} | {m['position_error']:.3f} | {m['row_consistency']:.3f} | "
            + (", ".join(goal) or "–")
            + " |"
        )
    _write_tables(run_dir, title, table, splits, "dense reward summed over steps", lines)
    return _written(
        title, table, splits, run_dir, [_success_figure(table, splits, run_dir / "figures" / "success.png", title)]
    )


def episodes_figure(cfg: Config, run_dir: Path, path: Path, methods: int = 4) -> str | None:
    """A few evaluation episodes of the last split: the scene at the start, the goal and each method's
    last frame side by side (an env that can draw a state, ``render_state``: Stacking); None otherwise."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from envs.registry import make
    from pipelines.evaluate import slug

    env_id, seed = cfg.evaluate.splits[-1], cfg.policy.seeds[0]
    finals: dict[str, list] = {}
    for m in cfg.policy.methods:
        f = run_dir / "evaluate" / m / f"{slug(env_id)}-seed{seed}.json"
        last = json.loads(f.read_text()).get("final_objects") if m != "random" and f.exists() else None
        if last:
            finals[m] = last
    env = make(env_id, obs_mode="pixels", **cfg.evaluate.env_kwargs)
    if not finals or not hasattr(env.unwrapped, "render_state"):
        env.close()
        return None
    shown = list(finals)[:methods]
    n = min(len(v) for v in finals.values())
    fig, axes = plt.subplots(n, 2 + len(shown), figsize=(2.2 * (2 + len(shown)), 2.3 * n), squeeze=False)
    for e in range(n):
        frame, info = env.reset(seed=seed * 1_000 + 500 + e)  # the evaluation's own episodes
        panels = [("start", frame), ("goal", info["goal_image"])]
        panels += [(f"{m}: end", env.unwrapped.render_state(np.asarray(finals[m][e]))) for m in shown]
        for ax, (name, img) in zip(axes[e], panels):
            ax.imshow(img)
            ax.set_title(f"episode {e}: {name}", fontsize=7)
            ax.axis("off")
    env.close()
    fig.suptitle(f"{env_id}: the scene, the goal and where each method left it", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def _success_figure(table: dict[str, Any], splits: list[str], path: Path, title: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    path.parent.mkdir(parents=True, exist_ok=True)
    methods = list(table)
    x = np.arange(len(splits))
    w = 0.8 / max(len(methods), 1)
    fig, ax = plt.subplots(figsize=(max(8, 1.1 * len(splits)), 4))
    for k, m in enumerate(methods):
        means = [table[m][s]["mean"] for s in splits]
        stds = [table[m][s]["std"] for s in splits]
        ax.bar(x + (k - (len(methods) - 1) / 2) * w, means, w, yerr=stds, label=m, capsize=2)
    ax.set_xticks(x, splits, rotation=35, ha="right", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def _curves_figure(cfg: Config, run_dir: Path, path: Path) -> str | None:
    """Learning curves: real-env success against the real env steps a policy learned from (the datasets'
    and its own), against iterations, and each learner's training signal (PPO: imagined reward per
    step; the goal-conditioned learner: the share of its segments that end solved)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = sorted((run_dir / "policies").glob("*/seed*/curve.json"))
    if not curves:
        return None
    data = _env_steps(run_dir)["data"]
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(14, 3.8))
    for curve in curves:
        d = json.loads(curve.read_text())
        label = f"{d['meta']['method']} s{d['meta']['seed']}"
        it = [p["iteration"] for p in d["curve"]]
        c.plot(it, [p["reward"] for p in d["curve"]], label=label)
        if d["curve"] and "success" in d["curve"][0]:
            sr = [sum(p["success"].values()) / len(p["success"]) for p in d["curve"]]
            b.plot(it, sr, label=label)
            steps = [data + p.get("env_steps", 0) for p in d["curve"]]
            a.plot(steps, sr, marker="o" if len(set(steps)) == 1 else None, ms=3, label=label)
    a.set(xlabel="real env steps (datasets + own)", ylabel="success", title="success against real env steps")
    a.set(xscale="log", ylim=(-0.02, 1.05))
    b.set(xlabel="iteration", ylabel="success", title="real-env success (training tasks)", ylim=(-0.02, 1.05))
    c.set(xlabel="iteration", ylabel="training signal", title="imagined reward (PPO) / solved segments (HER)")
    a.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def print_report(report: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(Console().width, 120))  # whole tables in a log file too
    for heading, methods in learner_groups(list(report["table"])):
        t = Table(title=f"{report['title']}{': ' + heading if heading else ''}")
        t.add_column("setting")
        for m in methods:
            t.add_column(m, justify="right")
        for s in report["splits"]:
            t.add_row(s, *(_cell(report["table"][m][s]) for m in methods))
        console.print(t)
    console.print(f"table: {report['markdown']} (and .csv); figures: {', '.join(report['figures'])}")


# ------------------------------------------------------------------------------ several tasks
#: the appendix's tables over tasks, by the split each shows
TASK_TABLES = (
    ("A4", "train", "training split"),
    ("A5", "unseen_count", "unseen object numbers"),
    ("A6", "unseen_colour_shape", "unseen colours and shapes"),
)
#: Table A7: DAFT against DAFT without (factored) class template graphs
ABLATION = "daft-unfactored_template"


def _env_steps(task_dir: Path) -> dict[str, Any]:
    """Real env steps of a task's run: in its datasets, in each method's PPO on the real env, in evaluation."""
    import h5py

    data = 0
    for path in sorted((task_dir / "data").glob("*.h5")):
        with h5py.File(path, "r") as f:
            data += int(f.attrs["n_steps"])
    learned: dict[str, int] = {}
    for c in sorted(task_dir.glob("policies/*/seed*/curve.json")):
        meta = json.loads(c.read_text())["meta"]
        if "env_steps" in meta:
            learned[meta["method"]] = learned.get(meta["method"], 0) + int(meta["env_steps"])
    evaluation: dict[str, int] = {}
    for r in sorted(task_dir.glob("evaluate/*/*.json")):
        d = json.loads(r.read_text())
        n = round(d["length"] * len(d["successes"]))
        evaluation[d["method"]] = evaluation.get(d["method"], 0) + n
    return {"data": data, "learning": learned, "evaluation": evaluation}


def subruns(cfg: Config, run_dir: Path, task: str) -> list[tuple[str, Path]]:
    """A task's sub-runs and the suffix of their methods: ``RUN_DIR/TASK/`` (symbolic), or one per encoder,
    ``RUN_DIR/TASK/ENC/``, whose methods read ``daft (sa)`` and so on (pixels)."""
    if cfg.obs == "pixels" and cfg.encode.encoder is None:
        return [(f" ({enc})", run_dir / task / enc) for enc in cfg.encode.encoders]
    return [("", run_dir / task)]


def run_tasks_report(cfg: Config, run_dir: Path) -> dict[str, Any]:
    """Tables A4–A7 over a config's tasks (rows) and methods (columns), in markdown, CSV and a figure,
    with each method's real env steps and each task's reward-head and graph scores; a pixel run's
    methods once per encoder."""
    run_dir = Path(run_dir)
    tables: dict[str, dict[str, dict[str, Any]]] = {}  # task → method → split → cell
    steps: dict[str, Any] = {}
    extras: dict[str, Any] = {}  # "TASK" or "TASK (ENC)" → its outcome and model metrics
    for task in cfg.tasks:
        tables[task], steps[task] = {}, {"data": 0, "learning": {}, "evaluation": {}}
        for suffix, sub in subruns(cfg, run_dir, task):
            src = sub / "metrics" / "evaluate.json"
            if not src.exists():
                raise DaftError(f"no evaluation results at {src}; run `daft-rl evaluate` (or `daft-rl run`) first")
            tables[task].update({m + suffix: v for m, v in json.loads(src.read_text())["table"].items()})
            s = _env_steps(sub)
            steps[task]["data"] = s["data"]
            for k in ("learning", "evaluation"):
                steps[task][k].update({m + suffix: v for m, v in s[k].items()})
            extra: dict[str, Any] = {"dir": str(sub.relative_to(run_dir))}
            for name in ("outcome", "model"):
                p = sub / "metrics" / f"{name}.json"
                if p.exists():
                    extra[name] = json.loads(p.read_text())
            extras[task + suffix] = extra
    methods = list(next(iter(tables.values())))
    seeds = next(iter(next(iter(next(iter(tables.values())).values())).values()))["seeds"]
    over = "one policy seed" if seeds < 2 else f"mean ± std over {seeds} policy seeds"
    lines = [f"# {cfg.benchmark}: success rate, {over}", ""]
    rows_csv = []
    for name, split, what in TASK_TABLES:
        lines += [f"## Table {name}: {what}", "", "| task | " + " | ".join(methods) + " |"]
        lines.append("|---" * (len(methods) + 1) + "|")
        for task in cfg.tasks:
            cells = [(_cell(tables[task][m][split]) if split in tables[task][m] else "–") for m in methods]
            lines.append(f"| {task} | " + " | ".join(cells) + " |")
            for m in methods:
                if split in tables[task][m]:
                    v = tables[task][m][split]
                    rows_csv.append([name, task, m, split, f"{v['mean']:.4f}", f"{v['std']:.4f}", v["seeds"]])
        lines.append("")
    for controller in ("@options", ""):  # the planner's rows, then the policy's
        for suffix, _ in subruns(cfg, run_dir, cfg.tasks[0]):
            daft, ablation = "daft" + controller + suffix, ABLATION + controller + suffix
            if ablation in methods and daft in methods:
                lines += [f"## Table A7: DAFT{controller}{suffix} without class template graphs (training split)", ""]
                lines += [f"| task | {daft} | {daft} w/o class template graphs |", "|---|---|---|"]
                for task in cfg.tasks:
                    t = tables[task]
                    lines.append(f"| {task} | {_cell(t[daft]['train'])} | {_cell(t[ablation]['train'])} |")
                lines.append("")
    lines += ["## Real env steps", "", "Data: the task's datasets (every world model learns from them); learning: PPO"]
    lines += ["on the real env (model_free); evaluation: the episodes of this table, per method.", ""]
    lines += ["| task | data | " + " | ".join(f"{m} (learning + evaluation)" for m in methods) + " |"]
    lines.append("|---" * (len(methods) + 2) + "|")
    for task in cfg.tasks:
        s = steps[task]
        cells = [f"{s['learning'].get(m, 0):,} + {s['evaluation'].get(m, 0):,}" for m in methods]
        lines.append(f"| {task} | {s['data']:,} | " + " | ".join(cells) + " |")
    lines += ["", "## Reward and termination head (held-out steps, P > 0.5)", ""]
    lines += [
        "| task | success precision | success recall | failure precision | failure recall |",
        "|---|---|---|---|---|",
    ]
    fmt = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
    for label, extra in extras.items():
        o = extra.get("outcome")
        if o:
            h = o["held_out"]
            cells = [fmt(h[k][q]) for k in ("success", "failure") for q in ("precision", "recall")]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += ["", "## Class template graph against the true one (DAFT)", ""]
    if cfg.model is not None and cfg.model.step1.skip_success:
        lines += ["The edges between states and actions (G_ss, G_as): Step 1 sees no goal step, so the reward's", ""]
        lines[-2] += " parents are the reward head's to learn (D.2.3)."
    lines += ["| task | wrong edges | of | figure |", "|---|---|---|---|"]
    for label, extra in extras.items():
        mm = extra.get("model", {})
        for key, g in (mm.get("graphs") or {}).items():
            if key.startswith("template"):
                lines.append(f"| {label} ({key}) | {g['wrong']} | {g['edges']} | {extra['dir']}/figures/graphs.png |")
    (run_dir / "report.md").write_text("\n".join(lines) + "\n")
    with open(run_dir / "report.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["table", "task", "method", "split", "success_mean", "success_std", "seeds"])
        w.writerows(rows_csv)
    figure = _tasks_figure(cfg, tables, methods, run_dir / "figures" / "success.png")
    return {
        "tables": tables,
        "methods": methods,
        "steps": steps,
        "markdown": str(run_dir / "report.md"),
        "figures": [figure],
        "title": lines[0][2:],
    }


def _tasks_figure(cfg: Config, tables: dict[str, Any], methods: list[str], path: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(TASK_TABLES), figsize=(5 * len(TASK_TABLES), 3.8), sharey=True)
    x = np.arange(len(cfg.tasks))
    w = 0.8 / max(len(methods), 1)
    for ax, (name, split, what) in zip(np.atleast_1d(axes), TASK_TABLES):
        for k, m in enumerate(methods):
            cells = [tables[t][m].get(split, {"mean": 0.0, "std": 0.0}) for t in cfg.tasks]
            ax.bar(
                x + (k - (len(methods) - 1) / 2) * w,
                [c["mean"] for c in cells],
                w,
                yerr=[c["std"] for c in cells],
                label=m,
                capsize=2,
            )
        ax.set_xticks(x, cfg.tasks, rotation=20, ha="right", fontsize=8)
        ax.set_ylim(0, 1.05)
        ax.set_title(f"Table {name}: {what}", fontsize=9)
    np.atleast_1d(axes)[0].set_ylabel("success rate")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def print_tasks_report(report: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(Console().width, 120))  # whole tables in a log file too
    methods = report["methods"]
    tasks = list(report["tables"])
    for name, split, what in TASK_TABLES:
        t = Table(title=f"Table {name}: {what} — {report['title']}")

        def cell(task: str, m: str, split: str = split) -> str:
            row = report["tables"][task]
            return _cell(row[m][split]) if m in row and split in row[m] else "–"

        if len(methods) > 8:  # a pixel run's methods, once per encoder: down, so the table fits a terminal
            t.add_column("method")
            for task in tasks:
                t.add_column(task, justify="right")
            for m in methods:
                t.add_row(m, *(cell(task, m) for task in tasks))
        else:
            t.add_column("task")
            for m in methods:
                t.add_column(m, justify="right")
            for task in tasks:
                t.add_row(task, *(cell(task, m) for m in methods))
        console.print(t)
    console.print(f"tables: {report['markdown']} (and .csv); figures: {', '.join(report['figures'])}")
