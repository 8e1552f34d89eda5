"""Reports of evaluation results: a bar chart per metric (PNG) and a markdown table."""

from __future__ import annotations

from functools import partial
from pathlib import Path

from omega0.fileio import atomic_write, atomic_write_json, atomic_write_text

METRICS = (
    ("success_rate", "Success rate (%)", 100.0),
    ("score", "Score (stages done)", None),
    ("progress", "Task progress (%)", 100.0),
)


def markdown_table(report: dict) -> str:
    rows = ["| task | trials | stages | success rate (%) | score | progress (%) |", "|---|---:|---:|---:|---:|---:|"]
    for name, t in report["tasks"].items():
        rows.append(
            f"| {name} | {t['trials']} | {t['stages']} | {t['success_rate']:.1f} | {t['score']:.2f} | "
            f"{t['progress']:.1f} |"
        )
    o = report["overall"]
    rows.append(
        f"| **overall** | | {o['score_max']} | {o['success_rate']:.1f} | {o['score']:.2f} / {o['score_max']} | "
        f"{o['progress']:.1f} |"
    )
    return "\n".join(rows) + "\n"


def write_report(report: dict, out_dir: str | Path) -> list[Path]:
    """Write `<metric>.png` bar charts, `report.md` and `report.json` into out_dir."""
    import matplotlib  # lazy: matplotlib only for plots

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib only for plots

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    names = list(report["tasks"])
    shown = [n.replace("$", r"\$") for n in names]  # a task name is text, never mathtext
    for key, label, ymax in METRICS:
        values = [report["tasks"][n][key] for n in names]
        fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(names) + 2), 3.6), dpi=100)
        bars = ax.bar(range(len(names)), values, color="#3a6ea5")
        ax.set_xticks(range(len(names)), shown, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(label)
        if key == "score":
            ymax = max([report["tasks"][n]["stages"] for n in names] + [1])
            for i, n in enumerate(names):  # the maximum per task, as a tick above each bar
                ax.hlines(report["tasks"][n]["stages"], i - 0.4, i + 0.4, colors="#999999", linestyles="dashed")
        ax.set_ylim(0, ymax * 1.08)
        ax.bar_label(bars, fmt="%.1f", fontsize=7)
        of_max = f" / {report['overall']['score_max']}" if key == "score" else ""
        ax.set_title(f"{label}; overall {report['overall'][key]:.1f}" + of_max, fontsize=9)
        fig.tight_layout()
        path = atomic_write(out / f"{key}.png", partial(fig.savefig, format="png"))
        plt.close(fig)
        written.append(path)
    md = atomic_write_text(out / "report.md", markdown_table(report))
    js = atomic_write_json(out / "report.json", report, indent=2)
    return written + [md, js]
