"""Report of a campaign's results table (``barlift campaign report DIR [--out OUT]``).

Reads ``DIR/results.parquet`` (or, for a campaign still running or interrupted, the rows
appended so far to ``DIR/rows.jsonl`` when it holds more) and ``DIR/campaign.json`` (written by
:mod:`barlift.deploy.campaign_run`) and gives:

- the success rate overall and per criterion, each with its 95 % Wilson score interval
  (:func:`wilson`; E. B. Wilson, "Probable inference, the law of succession, and statistical
  inference", J. Am. Stat. Assoc. 22 (1927) 209–212), and the count of each outcome;
- the worst variants by each criterion (the largest violations of its first comparison; for
  a flag criterion the variants that fail it);
- PNG figures: ``success_vs_parameters.png`` (success rate with its Wilson interval per bin of
  each varied parameter: up to 5 equal-count bins for a number, one bin per value otherwise),
  ``metric_histograms.png`` (each metric a criterion uses, plus the headline ones, success and
  failure stacked) and ``failure_scatter.png`` (the two parameters that explain most
  failures, each variant coloured by success).

"Explain" is measured by the mutual information, in bits, between the failure indicator and
the parameter binned as for the success plot: I(F; B) = Σ p(b, f) log2(p(b, f) / (p(b) p(f))),
the reduction of the uncertainty about a variant's failure given its bin. The two parameters
with the highest I are scattered (ties: file order).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from .report import METRIC_ALIASES as ALIASES

Z95 = 1.959963984540054
HEADLINE = ("settled_time", "final_bar_error_xy", "d_band_fraction", "V_max", "bar_rms_outside")


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval (Wilson 1927) of a binomial proportion k/n at the normal quantile
    ``z`` (1.96: 95 %): centre (p̂ + z²/2n)/(1 + z²/n), half-width z/(1 + z²/n)·√(p̂(1−p̂)/n + z²/4n²).
    (0, 1) for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z / d * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, c - h), min(1.0, c + h)


def _numeric(vals: list) -> np.ndarray | None:
    try:
        a = np.array([np.nan if v is None else float(v) for v in vals], dtype=float)
    except (TypeError, ValueError):
        return None
    return a


def bins_of(vals: list, max_bins: int = 5) -> tuple[np.ndarray, list[str]]:
    """Bin index per value (−1: missing) and the bins' labels: up to ``max_bins`` equal-count
    bins of a number with more distinct values than that, else one bin per distinct value."""
    a = _numeric(vals)
    distinct = sorted({str(v) for v in vals if v is not None})
    if a is not None and np.isfinite(a).any() and len(set(a[np.isfinite(a)])) > max_bins:
        fin = a[np.isfinite(a)]
        edges = np.unique(np.quantile(fin, np.linspace(0, 1, max_bins + 1)))
        idx = np.clip(np.searchsorted(edges, a, side="right") - 1, 0, len(edges) - 2)
        idx[~np.isfinite(a)] = -1
        labels = [f"{edges[i]:.4g}–{edges[i + 1]:.4g}" for i in range(len(edges) - 1)]
        return idx, labels
    if a is not None and np.isfinite(a).all():
        uniq = sorted(set(a.tolist()))
        return np.array([uniq.index(x) for x in a.tolist()]), [f"{u:.4g}" for u in uniq]
    return np.array([distinct.index(str(v)) if v is not None else -1 for v in vals]), distinct


def mutual_information(fail: np.ndarray, idx: np.ndarray) -> float:
    """I(F; B) in bits between the failure flags and the bin indices (missing bins left out)."""
    ok = idx >= 0
    f, b = fail[ok].astype(int), idx[ok]
    n = len(f)
    if n == 0:
        return 0.0
    mi = 0.0
    for bb in np.unique(b):
        pb = np.mean(b == bb)
        for ff in (0, 1):
            pj = np.mean((b == bb) & (f == ff))
            pf = np.mean(f == ff)
            if pj > 0:
                mi += pj * math.log2(pj / (pb * pf))
    return float(mi)


def load(dir_: str | Path) -> tuple[dict, list[dict]]:
    import pyarrow.parquet as pq

    d = Path(dir_)
    meta_p, table_p, rows_p = d / "campaign.json", d / "results.parquet", d / "rows.jsonl"
    if not meta_p.exists() or not (table_p.exists() or rows_p.exists()):
        missing = meta_p if not meta_p.exists() else table_p
        raise FileNotFoundError(f"{str(missing)!r} not found: is {str(d)!r} the --out of a barlift campaign?")
    meta = json.loads(meta_p.read_text())
    rows = pq.read_table(table_p).to_pylist() if table_p.exists() else []
    # a campaign still running (or killed) has more rows in rows.jsonl than in its last table
    live = _jsonl_rows(rows_p, meta) if rows_p.exists() else []
    return meta, (live if len(live) > len(rows) else rows)


def _jsonl_rows(path: Path, meta: dict) -> list[dict]:
    """The rows appended so far (a torn last line ignored), of this campaign's variants, in order."""
    order = {v["hash"]: v["index"] for v in meta.get("variants", [])}
    rows = []
    for line in path.read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
        if r.get("hash") in order:
            rows.append(r)
    return sorted(rows, key=lambda r: order[r["hash"]])


def _first_comparison(text: str):
    import re

    m = re.search(r"([A-Za-z_][A-Za-z0-9_]*)\s*(<=|>=|==|!=|<|>)\s*([-+]?[0-9.]+(?:[eE][-+]?[0-9]+)?)", text)
    return (m.group(1), m.group(2), float(m.group(3))) if m else None


def summarize(meta: dict, rows: list[dict], worst: int = 3) -> dict:
    """The numbers of the report (JSON-ready)."""
    n = len(rows)
    k = sum(bool(r.get("success")) for r in rows)
    out = {"campaign": meta.get("name"), "variants": len(meta.get("variants", [])), "rows": n,
           "success": {"k": k, "n": n, "rate": k / n if n else None, "wilson95": wilson(k, n)},
           "outcomes": {}, "criteria": {}, "explain": {}}
    for r in rows:
        out["outcomes"][r.get("outcome")] = out["outcomes"].get(r.get("outcome"), 0) + 1
    for name, text in meta.get("success", {}).items():
        col = f"ok:{name}"
        kk = sum(bool(r.get(col)) for r in rows)
        entry = {"text": text, "k": kk, "n": n, "rate": kk / n if n else None, "wilson95": wilson(kk, n)}
        cmp_ = _first_comparison(text)
        bad = [r for r in rows if not r.get(col)]
        if cmp_ is not None:
            metric, op, _ = cmp_
            key = ALIASES.get(metric, metric)
            sign = -1.0 if op in ("<", "<=") else 1.0  # worst first: largest for an upper bound
            bad.sort(key=lambda r: (r.get(key) is not None, sign * (r.get(key) if isinstance(r.get(key), int | float)
                                                                      else 0.0)))
            entry["worst"] = [{"variant": r["variant"], key: r.get(key), "outcome": r.get("outcome")}
                              for r in bad[:worst]]
        else:
            entry["worst"] = [{"variant": r["variant"], "outcome": r.get("outcome"), "reason": r.get("reason")}
                              for r in bad[:worst]]
        out["criteria"][name] = entry
    fail = np.array([not r.get("success") for r in rows], dtype=bool)
    for c in meta.get("columns", []):
        idx, _ = bins_of([r.get(c) for r in rows])
        out["explain"][c] = mutual_information(fail, idx)
    return out


def format_summary(s: dict) -> str:
    def pct(e):
        lo, hi = e["wilson95"]
        return (f"{e['k']}/{e['n']} = {100 * e['rate']:.1f} % (95 % Wilson {100 * lo:.1f}–{100 * hi:.1f} %)"
                if e["n"] else "no rows")

    lines = [f"campaign {s['campaign']}: {s['rows']} rows of {s['variants']} variants",
             f"success (every criterion): {pct(s['success'])}",
             "outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(s["outcomes"].items(), key=str))]
    for name, e in s["criteria"].items():
        lines.append(f"  {name} ({e['text']}): {pct(e)}")
        for w in e["worst"]:
            lines.append("      worst: " + ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                                                    for k, v in w.items()))
    if s["explain"]:
        lines.append("failures explained by (mutual information with failure, bits): "
                     + ", ".join(f"{k} {v:.3f}" for k, v in sorted(s["explain"].items(), key=lambda kv: -kv[1])))
    return "\n".join(lines)


def make_figures(meta: dict, rows: list[dict], s: dict, out: Path) -> list[Path]:
    from matplotlib.figure import Figure

    out.mkdir(parents=True, exist_ok=True)
    files = []
    succ = np.array([bool(r.get("success")) for r in rows])
    cols = meta.get("columns", [])
    # success vs each varied parameter
    if cols:
        nc = min(3, len(cols))
        nr = math.ceil(len(cols) / nc)
        fig = Figure(figsize=(5 * nc, 3.6 * nr), dpi=100)
        for i, c in enumerate(cols):
            ax = fig.add_subplot(nr, nc, i + 1)
            idx, labels = bins_of([r.get(c) for r in rows])
            rate, lo, hi, ns = [], [], [], []
            for b in range(len(labels)):
                m = idx == b
                kk, nn = int(succ[m].sum()), int(m.sum())
                w = wilson(kk, nn)
                rate.append(kk / nn if nn else np.nan)
                lo.append(w[0])
                hi.append(w[1])
                ns.append(nn)
            x = np.arange(len(labels))
            r = np.array(rate)
            ax.bar(x, r, color="tab:green", alpha=0.7)
            ax.errorbar(x, r, yerr=[r - np.array(lo), np.array(hi) - r], fmt="none", ecolor="k", capsize=3)
            for xx, nn in zip(x, ns):
                ax.text(xx, 1.02, f"n={nn}", ha="center", fontsize=7)
            ax.set_xticks(x)
            ax.set_xticklabels(labels, rotation=30, ha="right", fontsize=7)
            ax.set_ylim(0, 1.1)
            ax.set_ylabel("success rate")
            ax.set_title(c, fontsize=9)
            ax.grid(True, axis="y", alpha=0.3)
        fig.suptitle("Success rate per bin of each varied parameter (bars: 95 % Wilson interval)")
        fig.tight_layout()
        files.append(out / "success_vs_parameters.png")
        fig.savefig(files[-1])
    # metric histograms
    wanted = []
    for text in meta.get("success", {}).values():
        c = _first_comparison(text)
        if c is not None:
            wanted.append(ALIASES.get(c[0], c[0]))
    wanted += [h for h in HEADLINE if h not in wanted]
    series = []
    for mname in wanted:
        a = _numeric([r.get(mname) for r in rows])
        if a is not None and np.isfinite(a).any():
            series.append((mname, a))
    if series:
        nc = min(3, len(series))
        nr = math.ceil(len(series) / nc)
        fig = Figure(figsize=(5 * nc, 3.4 * nr), dpi=100)
        for i, (mname, a) in enumerate(series):
            ax = fig.add_subplot(nr, nc, i + 1)
            fin = np.isfinite(a)
            edges = np.histogram_bin_edges(a[fin], bins=min(20, max(3, int(fin.sum()))))
            ax.hist([a[fin & succ], a[fin & ~succ]], bins=edges, stacked=True, color=["tab:green", "tab:red"],
                    label=["success", "failure"])
            ax.set_title(f"{mname} ({int((~fin).sum())} not reached)" if (~fin).any() else mname, fontsize=9)
            ax.set_ylabel("variants")
            ax.grid(True, alpha=0.3)
            if i == 0:
                ax.legend(fontsize=7)
        fig.suptitle("Metric histograms (success / failure stacked)")
        fig.tight_layout()
        files.append(out / "metric_histograms.png")
        fig.savefig(files[-1])
    # scatter of the two parameters that explain most failures
    ranked = sorted(cols, key=lambda c: -s["explain"].get(c, 0.0))
    if len(ranked) >= 2:
        fig = Figure(figsize=(6.5, 5.2), dpi=100)
        ax = fig.add_subplot(1, 1, 1)
        cx, cy = ranked[:2]
        xs, ys = ([r.get(c) for r in rows] for c in (cx, cy))
        ax_x = _numeric(xs)
        ax_y = _numeric(ys)
        if ax_x is None:
            ix, lx = bins_of(xs)
            ax_x = ix.astype(float)
            ax.set_xticks(range(len(lx)), lx)
        if ax_y is None:
            iy, ly = bins_of(ys)
            ax_y = iy.astype(float)
            ax.set_yticks(range(len(ly)), ly)
        ax.scatter(ax_x[succ], ax_y[succ], c="tab:green", marker="o", label="success")
        ax.scatter(ax_x[~succ], ax_y[~succ], c="tab:red", marker="x", label="failure")
        ax.set_xlabel(f"{cx} (I = {s['explain'][cx]:.3f} bit)")
        ax.set_ylabel(f"{cy} (I = {s['explain'][cy]:.3f} bit)")
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.set_title("The two parameters that explain most failures (mutual information)", fontsize=9)
        fig.tight_layout()
        files.append(out / "failure_scatter.png")
        fig.savefig(files[-1])
    return files


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="barlift campaign report", description="Success rates and plots of a campaign")
    ap.add_argument("dir", help="the campaign's --out directory")
    ap.add_argument("--out", help="directory of the figures and summary (default DIR/report)")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    args = ap.parse_args(argv)
    try:
        meta, rows = load(args.dir)
    except FileNotFoundError as e:
        print(f"barlift campaign report: error: {e}", file=sys.stderr)
        return 2
    s = summarize(meta, rows)
    text = format_summary(s)
    print(json.dumps(s, indent=2, default=str) if args.json else text)
    out = Path(args.out) if args.out else Path(args.dir) / "report"
    files = make_figures(meta, rows, s, out)
    (out / "summary.json").write_text(json.dumps(s, indent=2, default=str) + "\n")
    (out / "summary.txt").write_text(text + "\n")
    print("figures: " + ", ".join(str(f) for f in files), file=sys.stderr if args.json else sys.stdout)
    return 0
