"""The batch summary over every configured subject: results/summary.csv and results/summary.html.

summary.csv has one row per (dataset, variant, split) and statistic ("mean" and "std" over subjects,
subject = "*", n_subjects = how many), then one row per subject (statistic "value"), with every metric
column of metrics.csv. The standard deviation is the sample one (ddof 1): empty for a single subject.
"""

import logging
from pathlib import Path

import pandas as pd

from avatar.eval.collect import METRIC_COLUMNS
from avatar.io.atomic import atomic_path
from avatar.report.html import esc, fmt, page, table, warning

log = logging.getLogger(__name__)

KEYS = ["dataset", "variant", "split"]
VALUES = [c for c in METRIC_COLUMNS if c not in ("dataset", "subject", "variant", "split", "data_source")]
SUMMARY_COLUMNS = ["dataset", "subject", "variant", "split", "statistic", "n_subjects", *VALUES, "data_source"]


def summarize(metrics_csvs) -> pd.DataFrame:
    """Every subject's metrics.csv -> the summary table (see the module docstring)."""
    paths = [Path(p) for p in metrics_csvs]
    if not paths:
        raise ValueError("summary: no metrics.csv given (no subjects configured?)")
    frames, owner = [], {}
    for p in paths:
        df = pd.read_csv(p)
        missing = [c for c in ("dataset", "subject", "variant", "split") if c not in df]
        if missing:
            raise ValueError(f"{p}: metrics.csv lacks columns {missing}")
        for key in set(zip(df["dataset"].astype(str), df["subject"].astype(str))):
            if key in owner:
                raise ValueError(f"{p}: subject {'/'.join(key)} is also in {owner[key]} (a copied metrics.csv?)")
            owner[key] = p
        frames.append(df.reindex(columns=METRIC_COLUMNS))
    rows = pd.concat(frames, ignore_index=True)
    rows[VALUES] = rows[VALUES].apply(pd.to_numeric, errors="coerce")
    grouped = rows.groupby(KEYS, sort=False)
    parts = []
    for stat in ("mean", "std"):
        agg = getattr(grouped[VALUES], stat)().reset_index()
        agg["statistic"], agg["subject"], agg["group"] = stat, "*", range(len(agg))
        agg["n_subjects"] = grouped["subject"].nunique().values
        agg["data_source"] = grouped["data_source"].agg(lambda s: ",".join(sorted(set(map(str, s))))).values
        parts.append(agg)
    # Groups in the order the subjects' metrics.csv list them (variants as configured), mean before std.
    aggregate = pd.concat(parts, ignore_index=True).sort_values(["group", "statistic"], kind="stable")
    subjects = rows.assign(statistic="value", n_subjects=1)
    return pd.concat([aggregate, subjects], ignore_index=True)[SUMMARY_COLUMNS]


def mean_std_view(aggregate: pd.DataFrame, columns: list) -> pd.DataFrame:
    """The mean and std rows of the summary as one row per (dataset, variant, split): "mean ± std" cells,
    the std to 2 significant digits (the mean alone where the std is empty: one subject); data sources are
    in the page's warning and the per-subject rows."""
    mean = aggregate[aggregate["statistic"] == "mean"].reset_index(drop=True)
    std = aggregate[aggregate["statistic"] == "std"].reset_index(drop=True)
    view = mean[[c for c in columns if c not in VALUES and c not in ("subject", "statistic", "data_source")]].copy()
    for c in [c for c in columns if c in VALUES]:
        view[c] = [fmt(m) if pd.isna(d) or c == "n_frames" else f"{fmt(m)} ± {d:.2g}" if pd.notna(m) else ""
                   for m, d in zip(mean[c], std[c])]
    return view[[c for c in columns if c in view.columns]]


def write_summary(metrics_csvs, out_csv, out_html) -> pd.DataFrame:
    """Write summary.csv and summary.html; returns the table."""
    summary = summarize(metrics_csvs)
    with atomic_path(out_csv) as tmp:
        summary.to_csv(tmp, index=False, float_format="%.6g")
    shown = [c for c in SUMMARY_COLUMNS if c == "n_subjects" or c not in VALUES or summary[c].notna().any()]
    agg, per = summary[summary["statistic"] != "value"], summary[summary["statistic"] == "value"]
    sources = sorted(set(per["data_source"].astype(str)))
    body = [f"<h1>Summary: {per['subject'].nunique()} subjects</h1>"]
    if any(s.startswith("synthetic") for s in sources):
        body.append(warning(f"Some subjects are SYNTHETIC stand-ins (data_source: {', '.join(sources)})."))
    per_cols = [c for c in shown if c not in ("statistic", "n_subjects")]
    body += ["<h2>Mean ± standard deviation over subjects</h2>", table(mean_std_view(agg, shown), "aggregate", numbers=tuple(VALUES)),
             "<h2>Per subject</h2>", table(per[per_cols], "subjects"),
             f'<p class="note">From {len(list(metrics_csvs))} metrics.csv files; std is the sample standard '
             f"deviation (empty for one subject). Per-subject reports: {esc('results/{dataset}/{subject}/report.html')}.</p>"]
    with atomic_path(out_html) as tmp:
        tmp.write_text(page("summary", "\n".join(body)), encoding="utf-8")
    log.info("summary of %d subjects:\n%s", per["subject"].nunique(), agg[shown].to_string(index=False))
    return summary
