"""``omnibench report``: every view of a results folder, from ``results.parquet`` only.

Writes into the output folder::

    report.md, report.html     the tables and figures (HTML: one self-contained page
                               with the suite file and the environment); the method
                               table's columns defined under it (tables.METHOD_COLUMNS)
    tables/*.csv, tables/*.tex per-rig run tables and the per-method summary (booktabs)
    figures/*.png, *.pdf       held-out RMSE bars, cross-validation curves, sweeps,
                               ray-angle heat maps, held-out residual vectors; with
                               OUT/unwarp (``[suite.unwarp]``), the unwarped views and their numbers;
                               "Is this RMS good?" (the statistical columns, reports/statistics.py),
                               with OUT/montecarlo.csv "Does the method know how wrong it is?"
                               (reports/montecarlo.py), with seeds rows "Success over seeds"
                               (reports/success.py), with photometric rows "Photometric
                               calibration" (reports/photometric.py, tables/photometric_*.csv);
                               each only where its data are

No metric is recomputed here: every number is a column of the results.
"""

from __future__ import annotations

import re
from pathlib import Path

from . import figures as F
from . import html as H
from .metrics import METRICS
from .tables import (METHOD_COLUMNS, METHOD_RUNS, column_definitions_markdown, main_rows, method_summary, run_table,
                     to_latex, to_markdown)
from .detectors import HEAD as DETECTORS_HEAD, detectors_section
from .montecarlo import montecarlo_section
from .photometric import HEAD as PHOTOMETRIC_HEAD, photometric_section
from .statistics import statistics_section
from .success import success_section
from .unwarping import unwarp_section

ENV_COLUMNS = ["git_commit", "omnibench_version", "python_version", "numpy_version", "scipy_version",
               "opencv_version", "mitsuba_version", "drjit_version", "suite_sha256"]


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_")


def write_report(results_dir, out_dir=None, suite_text: str | None = None) -> Path:
    """Write the report of ``results_dir/results.parquet``; returns ``report.md``'s path."""
    import pandas as pd

    results_dir = Path(results_dir)
    out_dir = Path(out_dir) if out_dir else results_dir
    (out_dir / "tables").mkdir(parents=True, exist_ok=True)
    (out_dir / "figures").mkdir(parents=True, exist_ok=True)
    df = pd.read_parquet(results_dir / "results.parquet")
    if suite_text is None and (results_dir / "suite.toml").is_file():
        suite_text = (results_dir / "suite.toml").read_text()
    if "split" not in df.columns:
        df["split"] = "main"
    suite = str(df["suite"].iloc[0]) if len(df) else "?"
    colors = F.method_colors(df) if len(df) else {}
    figs = [f for fn in F.ALL for f in fn(df, out_dir / "figures", colors)] if len(df) else []

    md = [f"# omnibench report: suite `{suite}`", ""]
    html_sections: list[tuple[str, str]] = []
    counts = ", ".join(f"{k} {v}" for k, v in df["status"].value_counts().items())
    intro = f"{len(df)} runs ({counts})."
    md += [intro, ""]
    html_sections.append(("", f"<p>{intro} Files: <code>report.md</code>, <code>tables/</code>, "
                              "<code>figures/</code>.</p>"))

    summary = method_summary(df)
    summary.to_csv(out_dir / "tables" / "methods.csv", index=False)
    (out_dir / "tables" / "methods.tex").write_text(to_latex(summary, f"Methods measured by suite {suite}."))
    head = "Methods (the measured counterpart of Caron's Table 3.2)"
    md += [f"## {head}", "", to_markdown(summary), "", f"{METHOD_RUNS} The columns:", "",
           column_definitions_markdown(METHOD_COLUMNS), ""]
    html_sections.append((head, H.table_html(summary) + f"<p>{H.html.escape(METHOD_RUNS)} The columns:</p>"
                          + H.definitions_html(METHOD_COLUMNS)))

    md += ["## Figures", ""]
    fig_html = []
    for png, caption in figs:
        md += [f"![{png.stem}](figures/{png.name})", "", f"*{caption}*", ""]
        fig_html.append(H.image_html(png, caption))
    html_sections.append(("Figures", "\n".join(fig_html) or "<p>no successful run to plot</p>"))

    unwarping = unwarp_section(results_dir, out_dir / "figures", _slug)
    if unwarping:
        head = "Unwarping (Jeng and Tsai Figs. 12-13)"
        md += [f"## {head}", ""] + unwarping[0]
        html_sections.append((head, unwarping[1]))

    # issue 15: the statistics of the main split, the Monte-Carlo stage's summary files, the seeds stage's rows
    for head, section in (("Is this RMS good?", statistics_section(df, out_dir / "figures", _slug)),
                          ("Does the method know how wrong it is?",
                           montecarlo_section(results_dir, out_dir / "figures", _slug)),
                          ("Success over seeds", success_section(df, out_dir / "figures", _slug))):
        if section:
            md += [f"## {head}", ""] + section[0]
            html_sections.append((head, section[1]))

    detectors = detectors_section(results_dir, out_dir / "figures", _slug)  # issue 16: OUT/detectors.csv
    if detectors:
        md += [f"## {DETECTORS_HEAD}", ""] + detectors[0]
        html_sections.append((DETECTORS_HEAD, detectors[1]))

    photometric = photometric_section(df, out_dir / "tables")  # issue 17: photometric-* rows against their starts
    if photometric:
        md += [f"## {PHOTOMETRIC_HEAD}", ""] + photometric[0]
        html_sections.append((PHOTOMETRIC_HEAD, photometric[1]))

    for rig, g in main_rows(df).groupby("rig", sort=False):
        kind = g["rig_kind"].iloc[0]
        central = {True: "central", False: "non-central"}.get(g["central"].iloc[0], "central: unknown")
        t = run_table(g)
        t.to_csv(out_dir / "tables" / f"runs_{_slug(rig)}.csv", index=False)
        (out_dir / "tables" / f"runs_{_slug(rig)}.tex").write_text(to_latex(t, f"{rig} ({kind}, {central})."))
        head = f"{rig} ({kind}, {central})"
        md += [f"## {head}", "", to_markdown(t), ""]
        notes = [f"- {r['method']} / {r['obs_mode']} sigma={r['sigma_px']:g}: **{r['status']}**: "
                 + str(r["reason"])  # whole: a library's own message comes last in a long reason
                 for _, r in g[g["status"] != "ok"].iterrows()]
        md += notes + ([""] if notes else [])
        html_sections.append((head, H.table_html(t, status_col="status")
                              + ("<ul>" + "".join(f"<li>{H.html.escape(n[2:])}</li>" for n in notes) + "</ul>"
                                 if notes else "")))

    metrics_md = ["| column | unit | definition |", "|---|---|---|"]
    metrics_md += [f"| `{m.name}` | {m.unit} | {m.doc} |" for _, m in METRICS.items()]
    md += ["## Metrics", ""] + metrics_md + [""]
    import pandas as pd  # noqa: F811

    html_sections.append(("Metrics", H.table_html(pd.DataFrame(
        [{"column": m.name, "unit": m.unit, "definition": m.doc} for _, m in METRICS.items()]))))
    first = df.iloc[0] if len(df) else {}
    env = [f"{c}: {first.get(c, '?')}" for c in ENV_COLUMNS if c in df.columns]
    md += ["## Environment", ""] + [f"- `{e}`" for e in env] + [""]
    html_sections.append(("Environment", H.pre("\n".join(env))))
    if suite_text:
        md += ["## Suite file", "", "```toml", suite_text.rstrip(), "```", ""]
        html_sections.append(("Suite file", H.pre(suite_text)))

    (out_dir / "report.html").write_text(H.page(f"omnibench report: suite {suite}", html_sections))
    path = out_dir / "report.md"
    path.write_text("\n".join(md) + "\n")
    return path
