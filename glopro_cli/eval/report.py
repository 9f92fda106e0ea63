"""Reports of an evaluation: report.csv (one row per sequence × person × variant), summary.md
(a table like the paper's Table I, means per variant), chi2.png, coverage.png, trajectories.png."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..io.atomic import atomic_path
from .tracking_metrics import summary_lines as tracking_summary_lines

TABLE_COLUMNS = (
    "G-MPJPE",
    "PA-MPJPE",
    "G-PVE",
    "G-Accel",
    "W-MPJPE100",
    "WA-MPJPE100",
    "RTE%",
    "jitter",
    "foot_sliding_mm",
    "G-MPJPE_observed",
    "G-MPJPE_unobserved",
    "coverage95",
    "state_NLL",
)


def write_reports(rows: list[dict], out: Path, title: str = "GloPro evaluation") -> pd.DataFrame:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.stats import chi2 as chi2_dist

    out.mkdir(parents=True, exist_ok=True)
    table = pd.DataFrame([{k: v for k, v in r.items() if not k.startswith("_")} for r in rows])
    with atomic_path(out / "report.csv") as tmp:
        table.to_csv(tmp, index=False, float_format="%.4f")
    cols = [c for c in TABLE_COLUMNS if c in table]
    # frame-weighted means per variant (every frame counts once)
    summary = table.groupby("variant", sort=False).apply(
        lambda d: pd.Series(
            {c: np.average(d[c].dropna(), weights=d.loc[d[c].notna(), "frames"]) if d[c].notna().any() else np.nan for c in cols}
        ),
        include_groups=False,
    )
    lines = [
        f"# {title}",
        "",
        f"{table['sequence'].nunique()} sequences, {len(table) // max(table['variant'].nunique(), 1)} "
        "person tracks; errors in mm (G-Accel in mm/frame², RTE in %, jitter in 10 m/s³); means weighted by frames.",
        "",
        "| variant | " + " | ".join(cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for name, r in summary.iterrows():
        lines.append(
            f"| {name} | "
            + " | ".join("—" if pd.isna(r[c]) else (f"{r[c]:.3f}" if c.startswith("coverage") else f"{r[c]:.1f}") for c in cols)
            + " |"
        )
    lines += tracking_summary_lines(rows)
    with atomic_path(out / "summary.md") as tmp:
        tmp.write_text("\n".join(lines) + "\n")

    calibrated = [r for r in rows if "_chi2" in r]
    by_variant: dict[str, np.ndarray] = {}
    for r in calibrated:
        by_variant.setdefault(r["variant"], []).append(r["_chi2"].ravel())
    by_variant = {k: np.concatenate(v) for k, v in by_variant.items()}
    fig, ax = plt.subplots(figsize=(6, 4))
    x = np.linspace(0, 20, 400)
    for name, v in by_variant.items():
        ax.hist(np.clip(v, 0, 20), bins=80, range=(0, 20), density=True, histtype="step", label=f"{name} (45 joints)")
    ax.plot(x, chi2_dist.pdf(x, 3), "k--", label="χ²₃ density")
    ax.set_xlabel("per-joint χ² = eᵀ Σ⁻¹ e")
    ax.set_ylabel("density")
    ax.legend()
    fig.tight_layout()
    _save(fig, out / "chi2.png")

    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    levels = np.linspace(0.01, 0.99, 99)
    for name, v in by_variant.items():
        ax.plot(levels, [(v <= chi2_dist.ppf(p, 3)).mean() for p in levels], label=name)
    ax.plot([0, 1], [0, 1], "k--", label="ideal")
    ax.set_xlabel("nominal coverage")
    ax.set_ylabel("empirical coverage")
    ax.legend()
    fig.tight_layout()
    _save(fig, out / "coverage.png")

    trajs = [r for r in rows if "_traj" in r and r["variant"] == rows[0]["variant"]][:6]
    if trajs:
        n = len(trajs)
        fig, axes = plt.subplots(1, n, figsize=(4 * n, 4), squeeze=False)
        for ax, r in zip(axes[0], trajs):
            gt, pred, cov = r["_traj"]
            ax.plot(gt[:, 0], gt[:, 2], "k-", label="GT")
            ax.plot(pred[:, 0], pred[:, 2], "C0-", label="predicted")
            for k in range(0, len(pred), 15):  # 2σ ellipses of the root in the ground plane
                _ellipse(ax, pred[k, [0, 2]], cov[k][np.ix_([0, 2], [0, 2])])
            ax.set_title(f"{r['sequence']} #{r['person']}", fontsize=9)
            ax.set_aspect("equal", "datalim")
            ax.set_xlabel("x (m)")
        axes[0][0].set_ylabel("z (m)")
        axes[0][0].legend(fontsize=8)
        fig.tight_layout()
        _save(fig, out / "trajectories.png")
    return summary


def _ellipse(ax, centre, cov2, nsig: float = 2.0):
    from matplotlib.patches import Ellipse

    w, V = np.linalg.eigh(cov2)
    w = np.sqrt(np.maximum(w, 0)) * nsig
    ang = np.degrees(np.arctan2(V[1, 1], V[0, 1]))
    ax.add_patch(Ellipse(centre, 2 * w[1], 2 * w[0], angle=ang, fill=False, color="C0", alpha=0.5, lw=0.8))


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    with atomic_path(path, suffix=".part.png") as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
