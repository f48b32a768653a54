"""report.md sections beyond Tables 6-8: version excerpts (Tables 2-5), the ICP-BP variants,
the jitter on/off comparison, refusals and the list of figures. Each returns its paragraphs
(none when the report lacks what it needs)."""

from __future__ import annotations

from typing import Any

from app.evaluation.paper import title
from app.evaluation.tables import pct


def md_table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


_md = md_table


def photometric_line(report: dict[str, Any]) -> str:
    p = report.get("source_photometric")
    if not p:
        return ""
    return (
        f" The photos' photometric jitter (scene.json): gain 1 +- {p['exposure']:g}, tone "
        f"exponent 1 +- {p['gamma']:g}, white balance 1 +- {p['white_balance']:g}."
    )


def versions(report: dict[str, Any]) -> list[str]:
    """Tables 2-5: the first queries of version 1 (four best, their averages' errors, mean
    scores) and version 2 (the best alone), per run; the full matrices are the CSVs."""
    excerpts = report.get("version_excerpts")
    if not excerpts:
        return []
    out = [
        "## Tables 2-5: version 1 (the four best and their averages) and version 2 (the best)",
        "The first queries of each run (and the figure query); every query is in "
        "`<b>_v1.csv` (Tables 2 and 4) and `<b>_v2.csv` (Tables 3 and 5). `avg k` = the error "
        "of the mean position of the top k, and in brackets the mean score of the top k.",
    ]
    for name, rows in excerpts.items():
        header = ["query", "best 4 (ref numbers)", "avg 1", "avg 2", "avg 3", "avg 4",
                  "min error (k)", "v2 error"]  # fmt: skip
        table = [
            [
                r["query"],
                ", ".join(str(b) for b in r["best"]),
                *[
                    f"{e:.2f} ({s:.4g})"
                    for e, s in zip(r["avg_errors"], r["avg_scores"], strict=True)
                ],
                f"{r['min_error']:.2f} ({r['best_average']})",
                f"{r['v2_error']:.2f}",
            ]
            for r in rows
        ]
        out += [f"### {title(name)}", _md(header, table)]
    return out


def icp_variants(report: dict[str, Any]) -> list[str]:
    runs = [n for n in report["backends"] if n.startswith("icp_bp")]
    if len(runs) < 2:
        return []
    counts = report.get("icp_salient_points", {})
    rows = []
    for n in runs:
        s = report["backends"][n]
        rows.append([
            title(n), counts.get(n, "?"), pct(s["n1"], s["n_queries"]),
            pct(s["n1_n2"], s["n_queries"]), pct(s["n1_by_pose"], s["n_queries"]),
            s["n_undecided"], f"{s['error_median']:.2f}",
        ])  # fmt: skip
    header = ["variant", "salient points (map)", "N1", "N1+N2", "N1 by pose",
              "no answer", "median error v2"]  # fmt: skip
    out = [
        "### ICP-BP: the thinning (the service's) and the paper's Algorithm 1",
        "Algorithm 1 keeps a point when its norm differs by at least 0.6 from the norm of every "
        "point kept before it, so a map keeps about one point per 0.6 of norm range; a photo "
        "left with fewer than 3 salient points cannot be aligned and has no answer.",
        _md(header, rows),
    ]
    config = report.get("icp_bp_config", {}).get("icp_bp")
    if config:
        cap = config["max_points"]
        out.append(
            "Parameters the paper does not give (ours): each photo's set capped at "
            + ("no limit" if cap is None else f"{cap} points")
            + f" (the lowest ranks of one seeded permutation of the map's points, seed "
            f"{config['seed']}), deletion cost tau = {config['tau']}, sets below "
            f"{config['min_points']} points not compared, ICP of at most "
            f"{config['icp_max_iterations']} iterations with pairs beyond "
            f"{config['icp_max_pair_distance']} left out of the fit."
        )
    return out


def versus(report: dict[str, Any]) -> list[str]:
    v = report.get("versus")
    if not v:
        return []
    a, b = v["label"], v["other_label"]
    header = ["backend", f"N1 ({a})", f"N1 ({b})", "N1 (paper)", f"N1+N2 ({a})",
              f"N1+N2 ({b})", "N1+N2 (paper)"]  # fmt: skip
    rows = []
    for name, pair in v["backends"].items():
        x, y = pair[a], pair[b]
        paper = report["paper"].get(name)
        rows.append([
            title(name), pct(x["n1"], x["n_queries"]), pct(y["n1"], y["n_queries"]),
            pct(paper["n1"], paper["n_queries"]) if paper else "n/a",
            pct(x["n1_n2"], x["n_queries"]), pct(y["n1_n2"], y["n_queries"]),
            pct(paper["n1_n2"], paper["n_queries"]) if paper else "n/a",
        ])  # fmt: skip
    out = [f"## Table 7 with the photometric jitter: {a} beside {b}", _md(header, rows)]
    if report["protocol"] != "given queries" and any(n.startswith("icp_bp") for n in v["backends"]):
        out.append(
            "ICP-BP compares the 3D points each photo observes, not its pixels; two renders of "
            "one scene share them, so its rows cannot differ between the two."
        )
    tv = v.get("tone_and_view")
    if tv:
        out.append(
            "The same views in both renders (same noise and blur draws): the median grey-level "
            f"histogram distance (Equation 1) between a view's two renders is "
            f"{tv['tone_median']:.2f}, against {tv['view_other_median']:.2f} between "
            f"neighbouring views of the {b} render ({tv['view_this_median']:.2f} in the {a} "
            f"one); the tone change exceeds one step of view for "
            f"{100 * tv['tone_above_view_other']:.0f}% of the photos (`photometric.png`)."
        )
    return out


def refusals(report: dict[str, Any]) -> list[str]:
    r = report.get("refusal")
    if not r:
        return []
    names = list(r["backends"])
    header = ["photo", *[title(n) for n in names]]
    rows = []
    for photo in r["outside_photos"]:
        cells = [photo]
        for n in names:
            verdict = r["backends"][n]["outside"][photo]
            cells.append("refused" if verdict["refused"] else "**localized**")
        rows.append(cells)
    rows.append(["refused, outside photos", *[
        pct(r["backends"][n]["outside_refused"], len(r["outside_photos"])) for n in names
    ]])  # fmt: skip
    rows.append(["refused, the map's own queries", *[
        pct(r["backends"][n]["own_refused"], r["backends"][n]["own_queries"]) for n in names
    ]])  # fmt: skip
    bounds = []
    for name, limits in (report.get("refusal_limits") or {}).items():
        if limits:
            bounds.append(
                f"{title(name)}: "
                + ", ".join(
                    f"{k} {'>=' if k == 'distinctive' else '<='} {v:.3g}"
                    for k, v in sorted(limits.items())
                )  # fmt: skip
            )
        else:
            bounds.append(f"{title(name)}: not calibrated (only its floors apply)")
    return [
        "## Refusals: photos of places the map does not cover, and the map's own queries",
        "SURF refuses below 20 features or 12 ratio-test matches (the service's defaults). "
        "The bounds this map calibrated for the others: " + "; ".join(bounds) + "."
        if bounds
        else "",
        "Outside photos are localized against the whole map as the service answers an upload; "
        "the map's own queries are judged against the references only, from their stored data. "
        "ICP-BP's and EMD's bounds were calibrated on the map's own photos (mostly these "
        "queries), so the second row is largely in-sample. Reasons are in `refusal.csv`.",
        _md(header, rows),
    ]


def figures(report: dict[str, Any]) -> list[str]:
    recs = report.get("figures")
    if report.get("figures_missing"):
        return ["## Figures", f"{report['figures_missing']}."]
    if not recs:
        return []
    rows = [
        [f"Figure {r['number']}" if r["number"] else "extra", f"`{r['file']}`", r["shows"]]
        for r in sorted(recs, key=lambda r: (r["number"] is None, r["number"] or 0, r["file"]))
    ]
    fq = report.get("figure_query", {})
    return [
        "## Figures",
        f"Figures 14-16 show query #{fq.get('seq')} (the paper's image 101 when the map has "
        "it). Figures 12, 13 and 17-19 are our reading of the paper's (its text for them is "
        "not quoted in our sources). The plotted values are in `figures.json`.",
        _md(["figure", "file", "what it shows"], rows),
    ]
