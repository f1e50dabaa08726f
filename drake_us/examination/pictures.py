"""Pictures of an examination benchmark run (matplotlib, imported when drawing).

From the ``trace`` of each ``run_episode`` result:

* ``best_frames.png``: per (volunteer, placement case) a row, per policy a column, the frame with
  the largest kidney fraction of the scan (re-rendered by the ultrasound simulator at that frame's
  pose and force) with the kidney's outline from the label map;
* ``angle_force.png``: probe angle from its scan-start orientation (deg) and true normal force
  (N) over the scan, per policy, with the volunteer's demonstrations in grey (angle from their
  orientation after the 5 s alignment);
* ``coverage.png``: the kidney seen along the beam (S z), each column of its voxels coloured by
  the fraction a scan-phase image plane covered (the sweep-coverage score).

``save_traces`` writes the traces as one ``.npz`` (no pickles: ``np.load(allow_pickle=False)``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from drake_us.anatomy import Tissue, make_patient
from drake_us.demos.dataset import DemoDataset
from drake_us.geometry import quat_geodesic_deg
from drake_us.scan.run import DEMO_ALIGN_S
from drake_us.views import ScoreConfig, kidney_voxels

#: At most this many (volunteer, case) rows per picture.
MAX_ROWS = 6
KIDNEY = (int(Tissue.KIDNEY_CAPSULE), int(Tissue.RENAL_SINUS))
COLOURS = {"expert": "tab:green", "skill": "tab:blue", "mc": "tab:purple", "hold": "tab:orange"}
#: Colours of named-model policies (``skill:NAME``, ``mc:NAME``), in order of appearance.
EXTRA_COLOURS = ("tab:red", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")


def policy_colours(policies: Sequence[str]) -> dict[str, str]:
    """A distinct colour per policy: ``COLOURS`` for the plain names, then ``EXTRA_COLOURS``."""
    out, k = {}, 0
    for p in policies:
        if p in COLOURS:
            out[p] = COLOURS[p]
        else:
            out[p] = EXTRA_COLOURS[k % len(EXTRA_COLOURS)]
            k += 1
    return out


def _groups(results: Sequence[dict]) -> list[tuple[int, int]]:
    seen: list[tuple[int, int]] = []
    for r in results:
        g = (r["volunteer"], r["case"])
        if g not in seen and r.get("trace"):
            seen.append(g)
    return seen[:MAX_ROWS]


def _policies(results: Sequence[dict]) -> list[str]:
    out: list[str] = []
    for r in results:
        if r["policy"] not in out:
            out.append(r["policy"])
    return out


def _find(results, v, c, p):
    return next((r for r in results if (r["volunteer"], r["case"], r["policy"]) == (v, c, p)
                 and r.get("trace")), None)


def save_traces(path: Path, results: Sequence[dict]) -> Path | None:
    """``v{V}_c{C}_{policy}/{name}`` arrays of every traced episode, compressed."""
    arrays = {f"v{r['volunteer']}_c{r['case']}_{r['policy']}/{k}": np.asarray(a)
              for r in results for k, a in (r.get("trace") or {}).items()}
    if not arrays:
        return None
    np.savez_compressed(path, **arrays)
    return path


def demo_traces(path: str | Path | None, volunteer: int, align_s: float = DEMO_ALIGN_S
                ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(time from the end of alignment (s), angle from the orientation there (deg), fz (N))
    of each of the volunteer's demonstrations in ``path`` (empty without a file)."""
    if path is None or not Path(path).is_file():
        return []
    out = []
    with DemoDataset(path) as ds:
        for key in ds.keys():
            if key[0] != volunteer:
                continue
            d = ds.load(key, images=False)
            keep = d.time - d.time[0] >= align_s
            if keep.sum() < 2:
                continue
            q = d.quat[keep]
            out.append((d.time[keep] - d.time[keep][0],
                        quat_geodesic_deg(q, np.broadcast_to(q[0], q.shape)),
                        d.wrench[keep, 2]))
    return out


def draw_pictures(out_dir: Path, results: Sequence[dict], demos_data: str | None = None
                  ) -> list[Path]:
    """The three pictures (see the module docstring); returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _groups(results)
    pols = _policies(results)
    colours = policy_colours(pols)
    if not groups:
        return []
    paths = []

    # best frame per episode
    fig, axes = plt.subplots(len(groups), len(pols), figsize=(2.6 * len(pols), 2.8 * len(groups)),
                             squeeze=False)
    for i, (v, c) in enumerate(groups):
        for j, p in enumerate(pols):
            ax = axes[i, j]
            ax.axis("off")
            r = _find(results, v, c, p)
            if r is None:
                continue
            tr = r["trace"]
            ax.imshow(tr["best_image"], cmap="gray", vmin=0, vmax=255)
            lab = tr["best_labels"]
            kid = (lab >= KIDNEY[0]) & (lab <= KIDNEY[1])
            if kid.any():
                ax.contour(kid.astype(float), levels=[0.5], colors="yellow", linewidths=0.6)
            t = float(tr["time_s"][int(tr["best_index"])])
            ax.set_title(f"v{v} case {c}: {p}\nkidney {tr['kidney_fraction'].max():.2f} at "
                         f"{t:.1f} s", fontsize=8)
    fig.suptitle("Best frame of each episode (largest kidney fraction; kidney outlined)",
                 fontsize=9)
    fig.tight_layout()
    paths.append(out_dir / "best_frames.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    # angle and force over time
    fig, axes = plt.subplots(len(groups), 2, figsize=(10, 2.4 * len(groups)), squeeze=False,
                             sharex=True)
    demo_cache: dict[int, list] = {}
    for i, (v, c) in enumerate(groups):
        if v not in demo_cache:
            demo_cache[v] = demo_traces(demos_data, v)
        for k, (t, a, f) in enumerate(demo_cache[v]):
            lbl = "demonstrations" if k == 0 else None
            axes[i, 0].plot(t, a, color="0.7", lw=0.7, label=lbl)
            axes[i, 1].plot(t, f, color="0.7", lw=0.7, label=lbl)
        for p in pols:
            r = _find(results, v, c, p)
            if r is None:
                continue
            tr = r["trace"]
            col = colours[p]
            axes[i, 0].plot(tr["time_s"], tr["angle_deg"], color=col, lw=1.2, label=p)
            axes[i, 1].plot(tr["time_s"], tr["force_N"], color=col, lw=1.2, label=p)
        axes[i, 0].set_ylabel(f"v{v} case {c}\nangle from start (deg)", fontsize=8)
        axes[i, 1].set_ylabel("normal force (N)", fontsize=8)
        axes[i, 0].set_xlim(0, max(r["scan_s"] for r in results))
    axes[0, 0].legend(fontsize=7, loc="upper left")
    for ax in axes[-1]:
        ax.set_xlabel("time from scan start (s)")
    fig.tight_layout()
    paths.append(out_dir / "angle_force.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    # coverage of the kidney
    fig, axes = plt.subplots(len(groups), len(pols), figsize=(2.6 * len(pols), 2.6 * len(groups)),
                             squeeze=False)
    vox_cache: dict[int, np.ndarray] = {}
    cfg = ScoreConfig()
    for i, (v, c) in enumerate(groups):
        if v not in vox_cache:
            vox_cache[v] = kidney_voxels(make_patient(v), cfg.voxel_m)
        vox = vox_cache[v]
        ij = np.round((vox[:, :2] - vox[:, :2].min(0)) / cfg.voxel_m).astype(int)
        shape = tuple(ij.max(0) + 1)
        total = np.zeros(shape)
        np.add.at(total, (ij[:, 0], ij[:, 1]), 1.0)
        for j, p in enumerate(pols):
            ax = axes[i, j]
            ax.set_xticks([])
            ax.set_yticks([])
            r = _find(results, v, c, p)
            if r is None:
                ax.axis("off")
                continue
            cov = np.unpackbits(r["trace"]["covered"], count=len(vox)).astype(bool)
            hit = np.zeros(shape)
            np.add.at(hit, (ij[cov, 0], ij[cov, 1]), 1.0)
            frac = np.where(total > 0, hit / np.maximum(total, 1), np.nan)
            ax.imshow(frac.T, origin="lower", cmap="viridis", vmin=0, vmax=1)
            ax.set_title(f"v{v} case {c}: {p}\ncoverage {r['coverage']:.2f}", fontsize=8)
    fig.suptitle("Kidney seen along the beam (S x cranial →, S y ↑):\nfraction of each "
                 "column within ±2 mm of a scan plane", fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / "coverage.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)
    return paths
