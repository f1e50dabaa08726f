"""Writing the evaluation's outputs: markdown tables in the paper's layout, CSV, JSON, boxplots
(the paper's Fig. 5 layout: one panel per error) and the t-SNE picture of the latent nodes
(Supplementary #4), per task and as a five-task summary."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drake_us.evaluation.harness import MethodResult, TaskResult
from drake_us.evaluation.metrics import ERROR_NAMES, ERROR_UNITS, summarize
from drake_us.evaluation.reference import PAPER_TABLE_OF_TASK, paper_ratios
from drake_us.skills.gmr import logsumexp
from drake_us.skills.policy import canonical_w

CSV_FIELDS = ("task", "key", "family", "label", "n_frames", "pose_mean", "pose_std",
              "force_mean", "force_std", "torque_mean", "torque_std", "fps", "fps_frames",
              "unstable_fraction", "adapted_fraction")
HEAD = ("| Methods | | Pose error (degree) | Force error (N) | Torque error (N·m) | FPS "
        "| Unstable (adapted) |")
SEP = "|---|---|---|---|---|---|---|"


def _fmt_frac(f: float | None) -> str:
    return "—" if f is None else f"{100 * f:.1f} %"


def _fmt_fps(f: float | None) -> str:
    return "—" if f is None else f"{f:.2f}"


def _row_md(r: MethodResult, first: str) -> str:
    cells = [first, r.label]
    cells += [summarize(r.errors[n]).fmt(2 if n != "torque" else 3) for n in ERROR_NAMES]
    cells += [_fmt_fps(r.fps), _fmt_frac(r.unstable_fraction)]
    return "| " + " | ".join(cells) + " |"


def table_md(rows: list[MethodResult], title: str) -> str:
    """The paper's layout: MC rows by N, then GMM rows by m-sigma, per reading; then GMR and the
    training-mean floor."""
    out = [f"### {title}", "", HEAD, SEP]
    last = None
    for r in rows:
        name = {"MC": "MC", "GMR": "GMR", "baseline": "Mean",
                "reference": "Reference"}.get(r.family, r.family)
        out.append(_row_md(r, name if name != last else ""))
        last = name
    return "\n".join(out) + "\n"


def _ordered(rows: list[MethodResult]) -> list[MethodResult]:
    order = {"MC": 0, "GMM (mass)": 1, "GMM (literal)": 2, "GMR": 3, "reference": 4,
             "baseline": 5, "next step": 6}
    return sorted(rows, key=lambda r: (order.get(r.family, 9), rows.index(r)))


def state_table_md(rows: list[MethodResult], title: str) -> str:
    out = [f"### {title}", "",
           "| Predictor of w(t+1) | Pose error (degree) | Force error (N) | Torque error (N·m) "
           "| FPS | Unstable (adapted) |", "|---|---|---|---|---|---|"]
    for r in rows:
        cells = [r.label] + [summarize(r.errors[n]).fmt(2 if n != "torque" else 3)
                             for n in ERROR_NAMES]
        cells += [_fmt_fps(r.fps), _fmt_frac(r.unstable_fraction)]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def _csv_rows(task: str, rows: list[MethodResult]) -> list[dict[str, Any]]:
    out = []
    for r in rows:
        d: dict[str, Any] = {"task": task, "key": r.key, "family": r.family, "label": r.label,
                             "n_frames": int(r.errors["pose"].size), "fps": r.fps,
                             "fps_frames": r.fps_frames, "unstable_fraction": r.unstable_fraction,
                             "adapted_fraction": r.adapted_fraction}
        for n in ERROR_NAMES:
            s = summarize(r.errors[n])
            d[f"{n}_mean"], d[f"{n}_std"] = s.mean, s.std
        out.append(d)
    return out


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in CSV_FIELDS})


def _boxplot_methods(rows: list[MethodResult]) -> list[MethodResult]:
    return [r for r in rows if r.family in ("MC", "GMM (mass)", "GMM (literal)")]


def _box_label(r: MethodResult) -> str:
    if r.family == "MC":
        return f"MC {r.key.split('_')[1]}"
    m = r.key.split("_")[1].replace("sigma", "σ")
    return f"GMM {m}\n{r.family[5:-1]}"


def _box_colour(r: MethodResult) -> str:
    return {"MC": "#9ecae1", "GMM (mass)": "#bdbdbd", "GMM (literal)": "#fdd0a2"}[r.family]


def boxplots(path: Path, rows_by_task: dict[str, list[MethodResult]], title: str) -> None:
    """Three panels (pose, force, torque); per task a group of boxes, one per method (outliers
    not drawn: whiskers at 1.5 IQR)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(rows_by_task)
    methods = _boxplot_methods(rows_by_task[tasks[0]])
    per = len(methods)
    width = max(8.0, 0.45 * per * len(tasks) + 2)
    fig, axes = plt.subplots(3, 1, figsize=(width, 9.5), constrained_layout=True)
    for ax, name in zip(axes, ERROR_NAMES, strict=True):
        data, pos, colours = [], [], []
        for ti, task in enumerate(tasks):
            ms = _boxplot_methods(rows_by_task[task])
            for mi, r in enumerate(ms):
                data.append(r.errors[name])
                pos.append(ti * (per + 1.5) + mi)
                colours.append(_box_colour(r))
        bp = ax.boxplot(data, positions=pos, widths=0.7, showfliers=False, patch_artist=True,
                        medianprops={"color": "k"})
        for patch, c in zip(bp["boxes"], colours, strict=True):
            patch.set_facecolor(c)
        ax.set_ylabel(f"{name} error ({ERROR_UNITS[name]})")
        ax.grid(axis="y", alpha=0.3)
        if len(tasks) == 1:
            ax.set_xticks(pos, [_box_label(r) for r in methods], fontsize=7)
        else:
            ax.set_xticks([ti * (per + 1.5) + (per - 1) / 2 for ti in range(len(tasks))], tasks)
    if len(tasks) > 1:
        from matplotlib.patches import Patch

        fams = dict.fromkeys(r.family for r in methods)
        axes[0].legend(handles=[Patch(facecolor=_box_colour(next(r for r in methods
                                                                  if r.family == f)), label=f)
                                for f in fams], fontsize=8, loc="upper right")
        axes[0].set_title(title + " (boxes per task, left to right: "
                          + ", ".join(_box_label(r).replace("\n", " ") for r in methods) + ")",
                          fontsize=8)
    else:
        axes[0].set_title(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def tsne_picture(path: Path, nodes_v: NDArray, nodes_w: NDArray, policy: Any, n: int, seed: int,
                 title: str, max_iter: int = 1000) -> dict[str, Any]:
    """sklearn t-SNE of (a subsample of) the standardised training nodes plus the component
    means, coloured by the component of highest responsibility."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sklearn.manifold import TSNE


    rng = np.random.default_rng(seed)
    k_total = nodes_v.shape[0]
    sel = np.sort(rng.choice(k_total, size=min(n, k_total), replace=False))
    nodes = np.concatenate([nodes_v[sel], canonical_w(nodes_w[sel])], axis=1)
    z = (nodes - policy.mean_) / policy.scale_
    g = policy.geometry_
    logr = g.log_weights[None] + g.component_log_pdf(z)
    logr -= logsumexp(logr)[:, None]
    comp = np.argmax(logr, axis=1)
    pts = np.concatenate([z, g.means], axis=0)
    perplexity = float(min(30.0, max(2.0, (pts.shape[0] - 1) / 3.5)))
    emb = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed,
               max_iter=max_iter).fit_transform(pts)
    k = g.n_components
    fig, ax = plt.subplots(figsize=(7, 6), constrained_layout=True)
    cmap = plt.get_cmap("tab20", k)
    # Means first and translucent: a component's nodes often sit in a tight cluster on it.
    sc = ax.scatter(emb[-k:, 0], emb[-k:, 1], c=np.arange(k), cmap=cmap, vmin=-0.5,
                    vmax=k - 0.5, s=220, marker="X", edgecolors="k", linewidths=0.8, alpha=0.45,
                    zorder=1)
    ax.scatter(emb[:-k, 0], emb[:-k, 1], c=comp, cmap=cmap, vmin=-0.5, vmax=k - 0.5, s=10,
               alpha=0.8, edgecolors="none", zorder=2)
    fig.colorbar(sc, ax=ax, label="GMM component", ticks=range(k))
    ax.set_title(f"{title}: t-SNE of {sel.size} training nodes ({nodes.shape[1]}-D), "
                 "X = component means", fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.savefig(path, dpi=110)
    plt.close(fig)
    counts = np.bincount(comp, minlength=k)
    return {"nodes": int(sel.size), "perplexity": perplexity,
            "components_used": int(np.sum(counts > 0)), "counts": counts.tolist()}


def _json_rows(rows: list[MethodResult]) -> list[dict[str, Any]]:
    return [r.to_dict() for r in rows]


def write_task(out: Path, result: TaskResult, meta: dict[str, Any]) -> None:
    """``table.md``, ``results.csv``, ``results.json``, ``errors.npz``, ``boxplots.png``."""
    out.mkdir(parents=True, exist_ok=True)
    rows = _ordered(result.rows)
    md = [f"## {result.task}", "", _caption(result.info), "", table_md(rows, result.task),
          "### m-sigma regions: measured coverage", "", coverage_md(result.info),
          verdict_md([result]), paper_md([result])]
    if result.state_rows:
        md += [state_table_md(result.state_rows,
                              f"{result.task}: next-step prediction, state-conditioned vs "
                              "image-only")]
    (out / "table.md").write_text("\n".join(md))
    write_csv(out / "results.csv", _csv_rows(result.task, rows + result.state_rows))
    (out / "results.json").write_text(json.dumps(
        {"meta": meta, "info": result.info, "rows": _json_rows(rows),
         "checks": checks([result])[result.task],
         "state_rows": _json_rows(result.state_rows)}, indent=2, default=_jd) + "\n")
    np.savez_compressed(out / "errors.npz", **{f"{r.key}__{n}": r.errors[n]
                                               for r in rows + result.state_rows
                                               for n in ERROR_NAMES})
    boxplots(out / "boxplots.png", {result.task: rows}, f"{result.task}: errors per method")


def _caption(info: dict[str, Any]) -> str:
    tr = info.get("unstable_fraction_train") or {}
    train_txt = ""
    if tr:
        train_txt = (" Unstable fraction of GMR on the training frames (for comparison): "
                     + ", ".join(f"{r} {m}σ {100 * v:.1f} %" for r, d in tr.items()
                                 for m, v in d.items()) + ".")
    return (f"Every row on the same {info['eval_frames']} evenly spaced of "
            f"{info['test_frames']} test frames ({len(info['test_demos'])} demonstrations); "
            f"models trained on {info['train_frames']} frames "
            f"({'reused from cache' if info['models_reused'] else 'trained in this run'}); "
            f"MC scorer objective: {info.get('mc_objective')}. "
            f"FPS: batch one, median over {info['timing_frames']} frames (MC at large N on "
            "fewer: see fps_frames in results.csv)." + train_txt)


def coverage_md(info: dict[str, Any]) -> str:
    """The m-sigma regions' measured coverage beside the nominal mass."""
    cov = info.get("coverage") or {}
    out = ["| Reading | m | nominal | held-out true nodes inside | training nodes inside "
           "| GMR predictions judged stable |", "|---|---|---|---|---|---|"]
    for reading, d in cov.items():
        for m, c in d.items():
            nom = "—" if not np.isfinite(c["nominal"]) else f"{100 * c['nominal']:.2f} %"
            out.append(f"| {reading} | {m} | {nom} | {100 * c['held_out_true']:.1f} % | "
                       f"{100 * c['train_true']:.1f} % | {100 * c['at_gmr_prediction']:.1f} % |")
    return "\n".join(out) + "\n"


def _jd(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def pooled_rows(results: list[TaskResult], state: bool = False) -> list[MethodResult]:
    """Five-task rows: per-frame errors pooled over the tasks' test frames, FPS the median of the
    tasks' FPS, fractions frame-weighted."""
    first = results[0].state_rows if state else results[0].rows
    out = []
    for r0 in first:
        same = [next((r for r in (t.state_rows if state else t.rows) if r.key == r0.key), None)
                for t in results]
        if any(r is None for r in same):  # a row some task lacks: pooling would mix frames
            continue
        errs = {n: np.concatenate([r.errors[n] for r in same]) for n in ERROR_NAMES}
        fps = [r.fps for r in same if r.fps is not None]
        n_fr = np.array([r.errors["pose"].size for r in same], float)

        def wavg(vals: list[float | None], n_fr: NDArray = n_fr) -> float | None:
            if any(v is None for v in vals):
                return None
            return float(np.sum(np.array(vals, float) * n_fr) / n_fr.sum())

        out.append(MethodResult(r0.key, r0.family, r0.label, errs,
                                float(np.median(fps)) if fps else None,
                                int(sum(r.fps_frames for r in same)),
                                wavg([r.unstable_fraction for r in same]),
                                wavg([r.adapted_fraction for r in same])))
    return out


def write_summary(out: Path, results: list[TaskResult], meta: dict[str, Any]) -> str:
    """``summary.md/.csv/.json`` and ``boxplots.png`` over all evaluated tasks; returns the
    markdown."""
    out.mkdir(parents=True, exist_ok=True)
    pooled = _ordered(pooled_rows(results))
    state = pooled_rows(results, state=True) if all(t.state_rows for t in results) else []
    names = ", ".join(t.task for t in results)
    md = [f"## Summary of {len(results)} task(s): {names}", "",
          "Errors pooled over every task's evaluation frames (every row on the same frames); "
          "FPS the median of the tasks' FPS; "
          "unstable fractions frame-weighted.", "", table_md(pooled, "All tasks")]
    md += [verdict_md(results), paper_md(results, pooled)]
    if state:
        md += [state_table_md(state, "All tasks: next-step prediction, state-conditioned vs "
                                     "image-only")]
    text = "\n".join(md)
    (out / "summary.md").write_text(text)
    rows = _csv_rows("all", pooled + state)
    for t in results:
        rows += _csv_rows(t.task, _ordered(t.rows) + t.state_rows)
    write_csv(out / "summary.csv", rows)
    (out / "summary.json").write_text(json.dumps(
        {"meta": meta, "tasks": [t.task for t in results], "pooled": _json_rows(pooled),
         "pooled_state": _json_rows(state), "checks": checks(results),
         "per_task": {t.task: {"info": t.info, "rows": _json_rows(_ordered(t.rows)),
                               "state_rows": _json_rows(t.state_rows)} for t in results}},
        indent=2, default=_jd) + "\n")
    boxplots(out / "boxplots.png", {t.task: _ordered(t.rows) for t in results},
             "Errors per task and method")
    return text


def paired_compare(a: NDArray, b: NDArray) -> dict[str, float]:
    """Paired comparison of per-frame errors ``a`` vs ``b`` (same frames): mean difference
    ``a - b``, its normal-approximation 95 % interval, and the two-sided Wilcoxon signed-rank
    p-value. (Neighbouring 10 Hz frames are correlated: the interval is optimistic.)"""
    from scipy.stats import wilcoxon

    d = np.asarray(a, float) - np.asarray(b, float)
    half = 1.96 * float(d.std(ddof=1)) / np.sqrt(d.size) if d.size > 1 else float("inf")
    p = float(wilcoxon(d).pvalue) if d.size > 1 and np.any(d != 0) else 1.0
    return {"diff": float(d.mean()), "ci_low": float(d.mean()) - half,
            "ci_high": float(d.mean()) + half, "p": p}


def _verdict(c: dict[str, float], alpha: float = 0.01) -> str:
    if c["p"] < alpha and c["ci_high"] < 0:
        return "better"
    if c["p"] < alpha and c["ci_low"] > 0:
        return "worse"
    return "tie"


def checks(results: list[TaskResult]) -> dict[str, Any]:
    """Like with like, per task and error: every GMM row (each reading and m) and plain GMR
    against MC's best row for that error (paired on the same frames); the policy's default row
    against the k-NN-on-pixels reference; how MC's FPS scales with N; whether MC's errors fall
    with N."""
    out: dict[str, Any] = {}
    for t in results:
        mc = [r for r in t.rows if r.family == "MC"]
        cands = [r for r in t.rows if r.family.startswith("GMM") or r.family == "GMR"]
        ref = next((r for r in t.rows if r.key == "knn_pixels"), None)
        d: dict[str, Any] = {"rows": {}}
        for r in cands:
            d["rows"][r.key] = {}
            for n in ERROR_NAMES:
                best = min(mc, key=lambda x, n=n: float(x.errors[n].mean()))
                c = paired_compare(r.errors[n], best.errors[n])
                c.update({"mean": float(r.errors[n].mean()), "best_mc": best.key,
                          "best_mc_mean": float(best.errors[n].mean()), "verdict": _verdict(c)})
                if ref is not None:
                    cr = paired_compare(r.errors[n], ref.errors[n])
                    c.update({"knn_pixels_mean": float(ref.errors[n].mean()),
                              "vs_knn_pixels": cr, "at_or_below_knn_pixels":
                              bool(c["mean"] <= float(ref.errors[n].mean()))})
                d["rows"][r.key][n] = c
        ns = np.array([int(r.key.split("_")[1]) for r in mc], float)
        fps = np.array([r.fps if r.fps is not None else np.nan for r in mc], float)
        if ns.size >= 2 and np.all(fps > 0):
            d["mc_fps_loglog_slope"] = float(np.polyfit(np.log(ns), np.log(fps), 1)[0])
        if ns.size >= 2:
            first, last = mc[int(np.argmin(ns))], mc[int(np.argmax(ns))]
            d["mc_largest_vs_smallest_n"] = {
                n: paired_compare(last.errors[n], first.errors[n]) for n in ERROR_NAMES}
        gfps = [r.fps for r in cands if r.fps is not None and r.family.startswith("GMM")]
        d["gmm_fps_min"] = float(min(gfps)) if gfps else None
        out[t.task] = d
    return out


def verdict_md(results: list[TaskResult]) -> str:
    """Per task: each GMM row against MC's best row for the error, paired on the same frames."""
    c = checks(results)
    lines = ["### Like with like: each GMM row against MC's best row (same frames, paired)", "",
             "Cells: our mean − best MC mean (its N) and the Wilcoxon verdict at p < 0.01 "
             "(better / worse / tie); last columns: against k-NN on 32x32 pixels.", "",
             "| Task | Row | Pose (degree) | Force (N) | Torque (N·m) | vs k-NN pixels: "
             "pose | force |", "|---|---|---|---|---|---|---|"]
    for task, d in c.items():
        for key, e in d["rows"].items():
            cells = []
            for n in ERROR_NAMES:
                x = e[n]
                cells.append(f"{x['diff']:+.2f} (N={x['best_mc'].split('_')[1]}) "
                             f"{x['verdict']}")
            kn = []
            for n in ("pose", "force"):
                x = e[n]
                if "vs_knn_pixels" in x:
                    kn.append(f"{x['mean']:.2f} vs {x['knn_pixels_mean']:.2f} "
                              f"({_verdict(x['vs_knn_pixels'])})")
                else:
                    kn.append("—")
            lines.append(f"| {task} | {key} | " + " | ".join(cells) + " | " + " | ".join(kn)
                         + " |")
    lines += ["", "| Task | MC at largest N − smallest N: pose | force | MC FPS ~ N^slope "
                  "| min GMM FPS |", "|---|---|---|---|---|"]
    for task, d in c.items():
        g = d.get("mc_largest_vs_smallest_n")
        cells = ["—", "—"] if g is None else [
            f"{g[n]['diff']:+.2f} ({_verdict(g[n])})" for n in ("pose", "force")]
        slope = d.get("mc_fps_loglog_slope")
        gf = d.get("gmm_fps_min")
        lines.append(f"| {task} | {cells[0]} | {cells[1]} | "
                     f"{'—' if slope is None else f'{slope:.2f}'} | "
                     f"{'—' if gf is None else f'{gf:.1f}'} |")
    return "\n".join(lines) + "\n"


def paper_md(results: list[TaskResult], pooled: list[MethodResult] | None = None) -> str:
    """Our GMM/MC ratios (default GMM row, 3 sigma, and plain GMR, over MC's best row) and the
    k-NN reference, beside the paper's GMM (3 sigma) / best MC ratios."""

    lines = ["### Beside the paper: mean-error ratio GMM (3σ) / best MC", "",
             "Paper: Table I (its five-task summary) for intra-/inter-patient and the pooled "
             "rows, Supplementary #5 for inter-gender/age/BMI. Ours: the mass reading at 3σ. "
             "k-NN pixels / best MC: how far the images alone get.", "",
             "| Task | paper table | paper pose | ours pose | paper force | ours force "
             "| paper torque | ours torque | k-NN pixels/MC pose | force |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    sets = [(t.task, t.rows) for t in results]
    if pooled is not None and len(results) > 1:
        sets.append(("all (pooled)", pooled))
    for task, rows in sets:
        table = PAPER_TABLE_OF_TASK.get(task, "Table I (summary of five tasks)")
        pr = paper_ratios(table)
        by = {r.key: r for r in rows}
        mc = [r for r in rows if r.family == "MC"]
        g = by.get("gmm_3sigma_mass")
        cells = []
        for n in ERROR_NAMES:
            best = min(float(r.errors[n].mean()) for r in mc) if mc else float("nan")
            ours = float(g.errors[n].mean()) / best if g is not None else float("nan")
            cells += [f"{pr[n]:.2f}", f"{ours:.2f}"]
        kn = by.get("knn_pixels")
        kc = []
        for n in ("pose", "force"):
            best = min(float(r.errors[n].mean()) for r in mc) if mc else float("nan")
            kc.append("—" if kn is None else f"{float(kn.errors[n].mean()) / best:.2f}")
        lines.append(f"| {task} | {table.split(' (')[0]} | " + " | ".join(cells) + " | "
                     + " | ".join(kc) + " |")
    return "\n".join(lines) + "\n"
