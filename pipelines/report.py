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
    table: dict[str, dict[str, dict[str, float]]] = json.loads(src.read_text())["table"]
    splits = list(next(iter(table.values())))
    seeds = next(iter(next(iter(table.values())).values()))["seeds"]
    over = "one policy seed" if seeds < 2 else f"mean ± std over {seeds} policy seeds"
    title = f"Success rate on {cfg.benchmark}, {over}"
    methods = list(table)
    # settings down, methods across, as the appendix's tables (A3, A8)
    lines = [f"# {title}", "", "| setting | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
    for s in splits:
        lines.append(f"| {s} | " + " | ".join(_cell(table[m][s]) for m in methods) + " |")
    # the return shows what success hides: whether a policy moves objects toward their goals at all
    # (evaluations written before returns were aggregated have none: the table is then left out)
    if all("return_mean" in table[m][s] for m in methods for s in splits):
        lines += ["", "Mean episode return (dense reward: minus the goal distances summed over steps)", ""]
        lines += ["| setting | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
        for s in splits:
            cells = (_cell(table[m][s], "return_", 1) for m in methods)
            lines.append(f"| {s} | " + " | ".join(cells) + " |")
    (run_dir / "report.md").write_text("\n".join(lines) + "\n")
    with open(run_dir / "report.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "split", "success_mean", "success_std", "return_mean", "return_std", "seeds"])
        for method, row in table.items():
            for s in splits:
                r = {"return_mean": float("nan"), "return_std": float("nan"), **row[s]}
                w.writerow(
                    [
                        method,
                        s,
                        f"{r['mean']:.4f}",
                        f"{r['std']:.4f}" if r["seeds"] > 1 else "",
                        f"{r['return_mean']:.2f}",
                        f"{r['return_std']:.2f}" if r["seeds"] > 1 else "",
                        r["seeds"],
                    ]
                )
    figures = [_success_figure(table, splits, run_dir / "figures" / "success.png", title)]
    curves = _curves_figure(cfg, run_dir, run_dir / "figures" / "curves.png")
    if curves is not None:
        figures.append(curves)
    return {
        "title": title,
        "table": table,
        "splits": splits,
        "markdown": str(run_dir / "report.md"),
        "figures": figures,
    }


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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = sorted((run_dir / "policies").glob("*/seed*/curve.json"))
    if not curves:
        return None
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.5))
    for c in curves:
        d = json.loads(c.read_text())
        label = f"{d['meta']['method']} s{d['meta']['seed']}"
        it = [p["iteration"] for p in d["curve"]]
        a.plot(it, [p["reward"] for p in d["curve"]], label=label)
        if d["curve"] and "success" in d["curve"][0]:
            b.plot(it, [sum(p["success"].values()) / len(p["success"]) for p in d["curve"]], label=label)
    a.set(xlabel="PPO iteration", ylabel="imagined reward per step", title="reward in imagination")
    b.set(xlabel="PPO iteration", ylabel="success", title="real-env success (training tasks)", ylim=(0, 1.05))
    a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def print_report(report: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=report["title"])
    t.add_column("setting")
    methods = list(report["table"])
    for m in methods:
        t.add_column(m, justify="right")
    for s in report["splits"]:
        t.add_row(s, *(_cell(report["table"][m][s]) for m in methods))
    console = Console()
    console.print(t)
    console.print(f"table: {report['markdown']} (and .csv); figures: {', '.join(report['figures'])}")
