"""Fig. A4: what DAFT recovers against how much data it learns from.

For each share of the training episodes (``model.data_fraction``), DAFT's steps are trained afresh in
``RUN_DIR/datasize/pNNN/`` (the run's own datasets, the same held-out episodes) and measured as the
model stage measures: nSHD of the class template graphs and the interaction patterns, θ R² of the
linear probe, edge AUC. The table goes to ``RUN_DIR/metrics/datasize.json``, the figure to
``RUN_DIR/figures/data_size.png``. Success against data size (the figure's third panel in the paper)
waits for policies that solve the task; the one-step error stands in for it.
"""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from pipelines.config import Config, ConfigError, save_config

FRACTIONS = (0.1, 0.25, 0.5, 1.0)


def run_datasize(
    cfg: Config, run_dir: Path, fractions: tuple[float, ...] = FRACTIONS, progress: bool = True
) -> dict[str, Any]:
    """Train and measure DAFT at each fraction of the data; write the table and the figure."""
    from pipelines.model import run_model
    from pipelines.run import run_stages

    if cfg.model is None:
        raise ConfigError("the config has no 'model' section")
    if not fractions or any(not 0.0 < f <= 1.0 for f in fractions):
        raise ConfigError(f"--fractions: shares in (0, 1], got {list(fractions)}")
    run_dir = Path(run_dir)
    run_stages(cfg, run_dir, "collect", progress=progress)
    rows = []
    for f in sorted(set(fractions)):
        sub = run_dir / "datasize" / f"p{round(100 * f):03d}"
        sub.mkdir(parents=True, exist_ok=True)
        data = sub / "data"
        if not data.exists():  # the run's own datasets, read in place
            os.symlink(os.path.relpath(run_dir / "data", sub), data)
        sub_cfg = replace(cfg, model=replace(cfg.model, data_fraction=f, baselines=[]))
        save_config(sub_cfg, sub / "config.yaml")
        m = run_model(sub_cfg, sub, stage="all", progress=progress, baselines=[])
        rows.append(_row(f, m))
    table = {"fractions": rows, "daft_steps": list(cfg.model.daft_steps)}
    out = run_dir / "metrics" / "datasize.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(table, indent=2, default=float))
    table["figure"] = str(figure(rows, run_dir / "figures" / "data_size.png"))
    table["path"] = str(out)
    return table


def _row(fraction: float, m: dict[str, Any]) -> dict[str, Any]:
    """One fraction's figures from the model stage's metrics."""
    graphs = m.get("graphs", {})
    template = [g["nshd"] for k, g in graphs.items() if k.startswith("template")]
    patterns = [g["nshd"] for k, g in graphs.items() if k.startswith("pattern")]
    return {
        "fraction": fraction,
        "nshd_template": float(np.mean(template)) if template else None,
        "nshd_patterns": float(np.mean(patterns)) if patterns else None,
        "latent_r2": m.get("latent_r2", {}),
        "edge_auc": m.get("edge_auc"),
        "one_step_error": m.get("one_step_error", {}).get("daft"),
    }


def r2_names(rows: list[dict[str, Any]]) -> list[str]:
    """The θ R² columns to show: per class where the probe was fitted per class, else per latent."""
    names = sorted({k for r in rows for k in r["latent_r2"]})
    return [n for n in names if ", " in n] or names


def figure(rows: list[dict[str, Any]], path: Path) -> Path:
    """Three panels against the share of data: nSHD, θ R², and edge AUC with the one-step error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [100 * r["fraction"] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(11, 3.2))

    def line(a, key, label):
        ys = [r[key] for r in rows]
        if any(y is not None for y in ys):
            a.plot(x, [np.nan if y is None else y for y in ys], "o-", label=label)

    line(ax[0], "nshd_template", "class template graphs")
    line(ax[0], "nshd_patterns", "interaction patterns")
    ax[0].set_ylabel("nSHD (lower is better)")
    for name in r2_names(rows):
        ax[1].plot(x, [r["latent_r2"].get(name, np.nan) for r in rows], "o-", label=name)
    ax[1].set_ylabel("θ R² (linear probe)")
    line(ax[2], "edge_auc", "edge AUC")
    line(ax[2], "one_step_error", "one-step error")
    for a in ax:
        a.set_xlabel("% of the training data")
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
    fig.suptitle("Fig. A4: DAFT against data size")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
