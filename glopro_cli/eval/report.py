"""Reports of an evaluation: report.csv (one row per sequence × person × variant), summary.md
(a table like the paper's Table I, means per variant), chi2.png, coverage.png, calibration.png
(reliability diagram), trajectories.png."""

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
    "G-MPJPE_unobserved_still",
    "G-MPJPE_unobserved_constvel",
    "along_ray_mm",
    "feet_height_mm",
    "coverage50_observed",
    "coverage95_observed",
    "coverage50_unobserved",
    "coverage95_unobserved",
    "chi2_mean",
    "state_NLL",
)


def _calibration_line(table: pd.DataFrame) -> list[str]:
    """Which variance map each calibrated variant's figures are of (the `--ground` it was fitted
    with), as a paragraph; none without the column."""
    if "calibration_ground" not in table:
        return []
    named = table.dropna(subset=["calibration_ground"]).groupby("variant", sort=False)["calibration_ground"].first()
    if named.empty:
        return []
    parts = ", ".join(f"{v} `{g}`" for v, g in named.items())
    return [f"Variance maps (the `--ground` each was fitted with): {parts}.", ""]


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
    # frame-weighted means per variant (every frame counts once; a column over the observed,
    # unobserved or sampled frames only is weighted by their count)
    if "observed_frames" in table:
        table["unobserved_frames"] = table["frames"] - table["observed_frames"]
    summary = table.groupby("variant", sort=False).apply(
        lambda d: pd.Series({c: _frame_mean(d, c, _weight_column(c, d)) for c in cols}),
        include_groups=False,
    )
    lines = [
        f"# {title}",
        "",
        f"{table['sequence'].nunique()} sequences, {len(table) // max(table['variant'].nunique(), 1)} "
        "person tracks; errors in mm (G-Accel in mm/frame², RTE in %, jitter in 10 m/s³); means weighted by frames.",
        "",
        *_calibration_line(table),
        "| variant | " + " | ".join(cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for name, r in summary.iterrows():
        lines.append(
            f"| {name} | "
            + " | ".join("—" if pd.isna(r[c]) else (f"{r[c]:.3f}" if c.startswith("coverage") else f"{r[c]:.1f}") for c in cols)
            + " |"
        )
    lines += _world_error_tables(table)
    lines += _calibration_table(table)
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
    _plot_sampled_chi2(ax, calibrated)
    ax.plot(x, chi2_dist.pdf(x, 3), "k--", label="χ²₃ density")
    ax.set_xlabel("per-joint χ² = eᵀ Σ⁻¹ e (last bin: 20 or more)")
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
    if calibrated:
        _plot_reliability(calibrated, out / "calibration.png")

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


def _binned(table: pd.DataFrame, value: str, weight: str) -> pd.Series:
    """Per variant, the mean of column ``value`` weighted by the frame counts in ``weight``."""

    def one(d):
        ok = d[value].notna() & (d[weight] > 0)
        return np.average(d.loc[ok, value], weights=d.loc[ok, weight]) if ok.any() else np.nan

    return table.groupby("variant", sort=False).apply(one, include_groups=False)


def _world_error_tables(table: pd.DataFrame) -> list[str]:
    """summary.md's depth table (observed frames, by GT distance) and unseen-frames table (the
    model against the two reference predictors, by frames since the last observation)."""
    from .world_errors import DISTANCE_BINS, GAP_BINS

    lines: list[str] = []
    if "along_ray_mm" in table:
        head = ["all"] + [name for *_, name in DISTANCE_BINS]
        lines += [
            "",
            "## Root error along the viewing ray (observed frames; signed mean mm / mean |·| mm / % of distance; lateral mm)",
            "",
            "| variant | " + " | ".join(head) + " |",
            "|---|" + "---|" * len(head),
        ]
        cells = {}
        for name in head:
            sfx, w = ("", "observed_frames") if name == "all" else (f"_{name}", f"frames_{name}")
            cells[name] = [
                _binned(table, f"{c}{sfx}", w) for c in ("along_ray_mm", "along_ray_abs_mm", "along_ray_pct", "lateral_mm")
            ]
        for v in table["variant"].unique():
            row = []
            for name in head:
                a, b, c, d = (x.get(v, np.nan) for x in cells[name])
                row.append("—" if pd.isna(a) else f"{a:+.0f} / {b:.0f} / {c:+.1f} % / {d:.0f}")
            lines.append(f"| {v} | " + " | ".join(row) + " |")
    if any(f"gap_model_{n}" in table for *_, n in GAP_BINS):
        names = [n for *_, n in GAP_BINS]
        lines += [
            "",
            "## Unseen frames: joint error (mm) of the model / standing still / constant velocity, by time since the last observation",
            "",
            "| variant | "
            + " | ".join(f"{n} ({int(table[f'gap_frames_{n}'].sum() / max(table['variant'].nunique(), 1))} fr)" for n in names)
            + " |",
            "|---|" + "---|" * len(names),
        ]
        for v in table["variant"].unique():
            row = []
            for n in names:
                m, s, c = (
                    _binned(table, f"gap_{k}_{n}", f"gap_frames_{n}").get(v, np.nan) for k in ("model", "still", "constvel")
                )
                row.append("—" if pd.isna(m) else f"{m:.0f} / {s:.0f} / {c:.0f}")
            lines.append(f"| {v} | " + " | ".join(row) + " |")
    return lines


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


def _frame_mean(d: pd.DataFrame, column: str, weight: str) -> float:
    """The mean of ``column`` over the rows of ``d`` that have it, weighted by ``weight``."""
    ok = d[column].notna() & (d[weight] > 0)
    return float(np.average(d.loc[ok, column], weights=d.loc[ok, weight])) if ok.any() else np.nan


def _weight_column(column: str, table: pd.DataFrame) -> str:
    """The frame count a summary mean of ``column`` is weighted by: a column over the observed,
    unobserved or sampled frames (its name has the regime as a word: ``coverage95_observed``,
    ``G-MPJPE_unobserved_still``) by their count, else every frame."""
    words = column.split("_")
    for regime in ("unobserved", "observed", "sampled"):
        if regime in words and f"{regime}_frames" in table:
            return f"{regime}_frames"
    return "frames"


def _pooled(rows: list[dict], key: str, mask_key: str | None = None, regime: str | None = None) -> dict[str, np.ndarray]:
    """Per variant, the values ``key`` of all rows joined (the frames of ``regime`` only, by the
    rows' observed mask ``mask_key``)."""
    out: dict[str, list] = {}
    for r in rows:
        if key not in r:
            continue
        v = r[key]
        if regime is not None:
            v = v[r[mask_key] if regime == "observed" else ~r[mask_key]]
        out.setdefault(r["variant"], []).append(np.asarray(v).ravel())
    return {k: np.concatenate(v) for k, v in out.items()}


def _plot_sampled_chi2(ax, rows: list[dict]) -> None:
    """The ProHMR-style baseline in the χ² histogram: the 4,096-sample estimate of the same
    model and the propagated one, both on the frames the sampling was run for (half observed,
    half not: see ``eval.calibration.sample_frames``)."""
    analytic = _pooled(rows, "_chi2_sampled_analytic")
    for name, v in _pooled(rows, "_chi2_sampled").items():
        n = sum(r.get("sampled_frames", 0) for r in rows if r["variant"] == name)
        for x, what, ls in ((v, "4,096-sample estimate", ":"), (analytic[name], "propagated", "-.")):
            label = f"{name}, {what} ({n} sampled frames)"
            ax.hist(np.clip(x, 0, 20), bins=80, range=(0, 20), density=True, histtype="step", ls=ls, label=label)


def _plot_reliability(rows: list[dict], path: Path) -> None:
    """calibration.png: empirical against nominal coverage of χ²₃ at 10 ... 99 %, for the 45
    joints (left; with the 4,096-sample estimate) and the root position (right), observed
    frames solid, unobserved dashed."""
    import matplotlib.pyplot as plt

    from .calibration import RELIABILITY_LEVELS, coverage_curve

    levels = np.array(RELIABILITY_LEVELS)
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
    curves = (
        (axes[0], "_chi2", "_observed", ""),
        (axes[0], "_chi2_sampled", "_sampled_observed", ", 4,096 samples"),
        (axes[1], "_chi2_root", "_observed", ""),
    )
    for i, name in enumerate(dict.fromkeys(r["variant"] for r in rows)):
        mine = [r for r in rows if r["variant"] == name]
        for ax, key, mask_key, what in curves:
            for regime, ls in (("observed", "-"), ("unobserved", "--")):
                v = _pooled(mine, key, mask_key, regime).get(name)
                if v is None or not v.size:
                    continue
                style = dict(color=f"C{i}", ls=ls, marker="o" if not what else "x", ms=3, alpha=1.0 if not what else 0.6)
                ax.plot(levels, coverage_curve(v, levels=levels), label=f"{name}, {regime}{what} ({v.size:,})", **style)
    for ax, title in zip(axes, ("45 joints (3D)", "root position")):
        ax.plot([0, 1], [0, 1], "k:", lw=1, label="ideal")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("nominal coverage (χ²₃ region)")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_aspect("equal")
        ax.legend(fontsize=6, loc="upper left")
    axes[0].set_ylabel("empirical coverage")
    fig.tight_layout()
    _save(fig, path)


def _calibration_table(table: pd.DataFrame) -> list[str]:
    """summary.md's calibration table: coverage at 50/90/95/99 % and the χ² mean, of the joints
    and the root, on observed and unobserved frames."""
    from .calibration import REGIMES, level_name
    from .metrics import CHI2_LEVELS

    if "coverage50_observed" not in table:
        return []
    head = [f"{what} {regime}" for what in ("joints", "root") for regime in REGIMES]
    lines = [
        "",
        "## Calibration: empirical coverage at 50 / 90 / 95 / 99 % (χ²₃), χ² mean (ideal 3)",
        "",
        "| variant | " + " | ".join(head) + " | χ² mean (obs / unobs) | 4,096-sample cov95 |",
        "|---|" + "---|" * (len(head) + 2),
    ]
    for v, d in table.groupby("variant", sort=False):
        if d["coverage50_observed"].isna().all():
            continue
        cells = []
        for suffix in ("", "_root"):
            for regime in REGIMES:
                vals = [_frame_mean(d, f"coverage{level_name(lvl)}{suffix}_{regime}", f"{regime}_frames") for lvl in CHI2_LEVELS]
                cells.append(" / ".join("—" if pd.isna(x) else f"{x:.2f}" for x in vals))
        chi = [_frame_mean(d, f"chi2_mean_{regime}", f"{regime}_frames") for regime in REGIMES]
        cells.append(" / ".join("—" if pd.isna(x) else f"{x:.2f}" for x in chi))
        s = _frame_mean(d, "coverage95_sampled", "sampled_frames") if "sampled_frames" in d else np.nan
        cells.append("—" if pd.isna(s) else f"{s:.3f} ({int(d['sampled_frames'].sum())} frames)")
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    return lines
