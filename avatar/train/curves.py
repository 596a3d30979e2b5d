"""Loss curves next to a stage's artifacts: a CSV and a PNG plot."""

from pathlib import Path

import pandas as pd

from avatar.io.atomic import atomic_path


def write_curves(rows: list[dict], csv_path: str | Path, png_path: str | Path, title: str) -> None:
    """rows: one dict per logged iteration with "iteration" and loss terms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = pd.DataFrame(rows)
    with atomic_path(csv_path) as tmp:
        df.to_csv(tmp, index=False, float_format="%.6g")
    terms = [c for c in df.columns if c != "iteration"]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    fig.subplots_adjust(left=0.11, right=0.97, bottom=0.12, top=0.92)  # fixed margins: tight_layout costs ~1 s
    for term in terms:
        values = df[term].clip(lower=1e-12)
        ax.plot(df["iteration"], values, label=term)
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    with atomic_path(png_path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
