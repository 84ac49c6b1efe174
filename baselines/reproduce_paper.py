"""Reproduce the paper's Cases 1-4 in its authors' setup, and rows beyond it.

Runs :func:`rfs_swarm_env.experiments.paper.reproduce` for every row, draws the trajectory snapshots
(t = 0, 0.05, 0.10, 0.40 s; agents as red dots, targets as black crosses) and the mean-response
plot of Cases 1 and 2, and writes ``README.md`` (the committed one is ``docs/paper/README.md``)
with one Markdown table per case next to the numbers the paper reports and those its authors'
code produces (``docs/MATH.md`` §7).

Usage: ``python baselines/reproduce_paper.py [--out DIR | --update-docs] [--no-feedback]``.
By default everything goes to a fresh folder ``runs/paper-YYYYmmdd-HHMMSS``; ``--update-docs``
regenerates the committed ``docs/paper/`` in place. ``--no-feedback`` skips the GM-PHD
closed-loop rows, the slowest. Needs the ``plot`` extra (matplotlib).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rfs_swarm_env.experiments.feedback import FeedbackSetup, simulate_feedback
from rfs_swarm_env.experiments.paper import PaperResult, PaperSetup, reproduce
from rfs_swarm_env.utils.extras import missing_extra

DOCS_PAPER = os.path.join("docs", "paper")


def _pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (the ``plot`` extra, checked in :func:`main`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


SNAP_TIMES = (0.0, 0.05, 0.10, 0.40)
DPI = 80


@dataclass(frozen=True)
class Row:
    """One experiment of a table."""

    table: str
    label: str
    source: str  # "paper" (the paper's experiment, authors' setup) or "ours"
    case: str
    distance: str
    options: dict[str, Any] = field(default_factory=dict)
    feedback: FeedbackSetup | None = None
    figure: str | None = None  # snapshot file stem


ROWS: tuple[Row, ...] = (
    # ---- Case 1: L2 only
    Row("case1", "L2, start (+-3, +-3)", "paper", "case2", "l2", {"start": 3.0},
        figure="case1_far"),
    Row("case1", "L2, start (+-1.5, +-1.5)", "paper", "case2", "l2", {"start": 1.5},
        figure="case1_close"),
    Row("case1", "L2, start (+-3, +-3), H = 10, warm start", "ours", "case2", "l2",
        {"start": 3.0, "horizon": 10, "warm_start": True}, figure="case1_far_h10"),
    # ---- Case 2: L2 + quadratic, four targets
    Row("case2", "L2 + quadratic (H = 1)", "paper", "case2", "l2_quadratic", figure="case2"),
    Row("case2", "same, finite-difference BFGS (the authors' fminunc)", "ours", "case2",
        "l2_quadratic", {"gradient": "finite_difference", "solver": "BFGS"}),
    Row("case2", "L2 + quadratic, H = 5, warm start", "ours", "case2", "l2_quadratic",
        {"horizon": 5, "warm_start": True}),
    Row("case2", "L2 + quadratic, H = 10, warm start", "ours", "case2", "l2_quadratic",
        {"horizon": 10, "warm_start": True}, figure="case2_h10"),
    Row("case2", "L2 + soft-min (weight 1)", "ours", "case2", "l2_softmin", figure="case2_softmin"),
    Row("case2", "L2 + soft-min (weight 4 = the quadratic's far-field pull)", "ours", "case2",
        "l2_softmin", {"attraction_weight": 4.0}),
    Row("case2", "L2 + soft-min (weight 4), H = 10, warm start", "ours", "case2", "l2_softmin",
        {"attraction_weight": 4.0, "horizon": 10, "warm_start": True}),
    Row("case2", "disturbed swarm*, open loop (the paper's scheme)", "ours", "case2",
        "l2_quadratic", feedback=FeedbackSetup(feedback=False)),
    Row("case2", "disturbed swarm*, GM-PHD feedback", "ours", "case2", "l2_quadratic",
        feedback=FeedbackSetup(feedback=True), figure="case2_phd_feedback"),
    # ---- Case 3: three targets
    Row("case3", "L2 + quadratic (H = 1)", "paper", "case3", "l2_quadratic", figure="case3"),
    Row("case3", "L2 + quadratic, H = 10, warm start", "ours", "case3", "l2_quadratic",
        {"horizon": 10, "warm_start": True}),
    Row("case3", "L2 + soft-min (weight 4)", "ours", "case3", "l2_softmin",
        {"attraction_weight": 4.0}),
    # ---- Case 4: five targets
    Row("case4", "L2 + quadratic (H = 1)", "paper", "case4", "l2_quadratic", figure="case4"),
    Row("case4", "L2 + quadratic, target weights matched to the swarm (4/5 each)", "ours",
        "case4", "l2_quadratic", {"match_total_weight": True}, figure="case4_matched"),
    Row("case4", "L2 + soft-min (weight 4)", "ours", "case4", "l2_softmin",
        {"attraction_weight": 4.0}),
    Row("case4", "L2 + soft-min (weight 4), matched weights", "ours", "case4", "l2_softmin",
        {"attraction_weight": 4.0, "match_total_weight": True}),
    Row("case4", "L2 + quadratic, H = 10, warm start", "ours", "case4", "l2_quadratic",
        {"horizon": 10, "warm_start": True}),
    # ---- Cauchy-Schwarz
    Row("cs", "Cauchy-Schwarz, full 4-D state (authors' cost)", "paper", "case2",
        "cauchy_schwarz", figure="cs_full_state"),
    Row("cs", "Cauchy-Schwarz, positions only", "ours", "case2", "cauchy_schwarz",
        {"dims": (0, 1)}),
    Row("cs", "Cauchy-Schwarz, full state, H = 10, warm start", "ours", "case2",
        "cauchy_schwarz", {"horizon": 10, "warm_start": True}),
)  # fmt: skip

TABLES = {
    "case1": "Case 1: L2 alone, four targets at (+-1, +-1)",
    "case2": "Case 2: L2 + quadratic term, four targets at (+-1, +-1)",
    "case3": "Case 3: L2 + quadratic term, three targets (1, 1), (-1, 1), (-1, -1)",
    "case4": "Case 4: L2 + quadratic term, five targets (+-1, +-1) and (0, 0)",
    "cs": "Cauchy-Schwarz divergence, four targets at (+-1, +-1)",
}

# What the paper's text reports, and what its authors' code produces (MATH.md §7).
REFERENCE = {
    "case1": [
        ("paper (text)", "from (+-3, +-3): no converging solution; from (+-1.5, +-1.5): converges"),
        ("authors' code", "from (+-3, +-3): no convergence, gradient ~e^-8, u ~ 0, components "
         "drift outward; from (+-1.5, +-1.5): converges"),
    ],
    "case2": [
        ("paper (text)", "converges in about 0.17 s; steady-state error about 0.03"),
        ("authors' code", "worst distance about 0.05 at t = 0.17 s, about 0.013 at t = 0.4 s; "
         "sum u^2 about 1.28e9; peak acceleration about 8.5e3; about 1 ms per step"),
    ],
    "case3": [
        ("paper (text)", "densities 1 and 3 reach their targets; 2 and 4 share the third with "
         "about 0.30 steady-state error"),
        ("authors' code", "depends on how the symmetry breaks"),
    ],
    "case4": [
        ("paper (text)", "steady-state error about 0.17 for all densities"),
        ("authors' code", "worst distance about 0.15 at t = 0.17 s, about 0.25 at t = 0.4 s "
         "(4 unit masses cannot cover 5 targets)"),
    ],
    "cs": [
        ("paper (text)", "slower convergence than L2 (surface plot only)"),
        ("authors' code", "over the full 4-D state from (+-3, +-3): no convergence"),
    ],
}  # fmt: skip


def run_row(row: Row) -> PaperResult:
    if row.feedback is not None:
        setup = PaperSetup(case=row.case, distance=row.distance, **row.options)
        return simulate_feedback(setup, row.feedback)
    return reproduce(row.case, row.distance, **row.options)


# --------------------------------------------------------------------------- figures
def save_small(fig: Any, path: str) -> None:
    """Save at ``DPI`` as a 64-colour palette PNG (a few tens of kB)."""
    plt = _pyplot()
    from PIL import Image  # a dependency of matplotlib

    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    plt.close(fig)
    img = Image.fromarray(rgba[..., :3]).quantize(colors=64, method=Image.Quantize.MEDIANCUT)
    img.save(path, optimize=True)


def snapshot_figure(res: PaperResult, title: str, path: str) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(6.4, 6.4), sharex=True, sharey=True, dpi=DPI)
    grid = np.linspace(-5, 5, 80)
    X, Y = np.meshgrid(grid, grid)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    var = res.setup.agent_var
    for ax, t in zip(axes.ravel(), SNAP_TIMES, strict=True):
        k = res.index_at(t)
        means = res.states[k, :, :2]
        d2 = np.sum((pts[:, None, :] - means[None]) ** 2, axis=-1)
        dens = np.exp(-0.5 * d2 / var).sum(axis=1) / (2 * np.pi * var * means.shape[0])
        ax.contour(X, Y, dens.reshape(X.shape), levels=8, linewidths=0.6, cmap="Blues")
        pos = res.agent_positions[k]
        pos = pos[np.isfinite(pos[:, 0])]
        ax.plot(pos[:, 0], pos[:, 1], ".r", ms=2)
        tg = res.targets.means[:, :2]
        ax.plot(tg[:, 0], tg[:, 1], "xk", ms=8, mew=2)
        ax.set_title(f"time = {res.times[k]:.2f} s", fontsize=9)
        ax.set_xlim(-5, 5)
        ax.set_ylim(-5, 5)
        ax.set_aspect("equal")
        ax.grid(True, lw=0.3)
    for ax in axes[1]:
        ax.set_xlabel("x (m)")
    for ax in axes[:, 0]:
        ax.set_ylabel("y (m)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_small(fig, path)


def mean_response_figure(runs: dict[str, PaperResult], path: str) -> None:
    """Component positions vs time, Cases 1 and 2 (the paper's mean-response figure)."""
    plt = _pyplot()
    fig, axes = plt.subplots(4, 2, figsize=(7.0, 8.0), sharex=True, dpi=DPI)
    styles = {
        "L2 (+-3, +-3)": ("k", "--"),
        "L2 (+-1.5, +-1.5)": ("r", ":"),
        "L2 + quadratic (+-3, +-3)": ("b", "-"),
    }
    for label, res in runs.items():
        color, ls = styles[label]
        for i in range(4):
            for c in range(2):
                axes[i, c].plot(res.times, res.states[:, i, c], color=color, ls=ls, lw=1.5,
                                label=label if (i, c) == (0, 0) else None)  # fmt: skip
    tg = next(iter(runs.values())).targets.means
    for i in range(4):
        for c in range(2):
            ax = axes[i, c]
            ax.axhline(tg[i, c], color="g", ls=":", lw=1.5,
                       label="target" if (i, c) == (0, 0) else None)  # fmt: skip
            ax.set_ylim(-5, 5)
            ax.grid(True, lw=0.3)
            ax.set_ylabel(f"density {i + 1}: {'xy'[c]} (m)", fontsize=8)
    for c in range(2):
        axes[-1, c].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    fig.suptitle("Mean responses, Cases 1 and 2 (authors' setup)", fontsize=10)
    fig.tight_layout()
    save_small(fig, path)


# --------------------------------------------------------------------------- tables
def fmt(x: Any, digits: int = 3) -> str:
    if x is None:
        return "never"
    if isinstance(x, float):
        if x != 0 and (abs(x) >= 1e5 or abs(x) < 1e-3):
            return f"{x:.2e}"
        return f"{x:.{digits}f}"
    return str(x)


def table(rows: list[tuple[Row, PaperResult]], key: str) -> str:
    head = (
        "| variant | source | worst @0.17 s | mean @0.17 s | worst final | mean final "
        "| time to 0.05 (s) | sum u^2 | peak accel | solve ms/step |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for row, res in rows:
        s = res.summary()
        lines.append(
            f"| {row.label} | {row.source} | {fmt(s['worst_0.17'])} | {fmt(s['mean_0.17'])} "
            f"| {fmt(s['worst_final'])} | {fmt(s['mean_final'])} | {fmt(s['time_to_0.05'])} "
            f"| {fmt(s['effort'])} | {fmt(s['peak_accel'], 0)} | {fmt(s['solve_ms'], 2)} |"
        )
    for src, text in REFERENCE[key]:
        lines.append(f"| *{text}* | {src} | | | | | | | | |")
    return head + "\n".join(lines) + "\n"


README_HEAD = r"""# Reproduction of Doerr & Linares (ACC 2018), Cases 1-4

Regenerated by `python baselines/reproduce_paper.py --update-docs`
({when}, {machine}). Solve times are wall-clock per MPC step on this
machine, which was shared with other jobs: treat them as upper bounds. Library entry point:
`rfs_swarm_env.experiments.paper.reproduce(case, distance, start=..., **overrides)`.

**Setup (the authors' MATLAB code, `../../docs/MATH.md` §7).** Planar double integrator,
dt = 0.008 s, 50 steps (t = 0 .. 0.4 s); components at (+-3, +-3) moving *outward* at
(+-2, +-2) m/s; weight 1 and covariance 0.25 I for every component and target, not propagated;
one-step look-ahead, zero initial guess each step; R = 8e-7 I; 400 agents drawn around the
components with covariance 0.5 I, each following its component's control open loop.

**Which state dimensions the cost sees.** The authors' L2 and L2 + quadratic costs use the
**position marginals only** (2-D, pair covariance 0.5 I):
`600 (<f,f> - 2 <f,g>) + sum_ij (1/2) |m_i - n_j|^2_{(0.5 I)^-1} + u^T R u`. That is what makes
Case 1 fail from (+-3, +-3): the squared distance 8 over the pair covariance 0.5 gives a
gradient of order e^-8, the optimum control is ~0 and the components drift outward. Their
Cauchy-Schwarz cost, `0.5 ln<f,f> - ln<f,g>` (no scale), uses the **full 4-D state** with
0.25 I_4, and does not converge. With these choices the Case 2 and Case 4 numbers of the
authors' code are matched to three digits (tables below).

Rows marked **paper** are the paper's experiments in the authors' setup; rows marked **ours**
go beyond the paper, measured on the same metrics. Distances are from each component mean to
its nearest target (m); "time to 0.05" is the first time from which every component stays
within 0.05 m of a target; sum u^2 over all components and steps ((m/s^2)^2); peak accel is
max |u| over axes (m/s^2). The optimiser is L-BFGS-B with the exact (adjoint) gradient unless
the row says otherwise.

\* *Disturbed swarm* (ours): agents realise 90 % of the commanded acceleration plus
N(0, 50^2) m/s^2 noise, survive each step with probability 0.995, about 2 newborns per step
appear around the targets and join the nearest group (the library's simulator, a batch of one
swarm, in the arena [-6, 6]^2); detections with p_D = 0.95, 0.05 m noise, 10 clutter
returns per scan, each return marked with its group (one GM-PHD filter per group, batched). Open
loop, the commander propagates its own model as in the paper; with feedback it uses each
group's PHD estimate (expected count and mean). For these rows the distances are those of
the *true* group means (mean of the group's alive agents).
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--out",
        default=None,
        help="output folder (default: a fresh runs/paper-YYYYmmdd-HHMMSS; docs/paper/ only "
        "with --update-docs)",
    )
    where.add_argument(
        "--update-docs",
        action="store_true",
        help=f"regenerate the committed {DOCS_PAPER}/ (README.md and figures) in place",
    )
    parser.add_argument(
        "--no-feedback", action="store_true", help="skip the GM-PHD closed-loop rows (slowest)"
    )
    return parser


def output_folder(args: argparse.Namespace) -> str:
    """``--out``, ``docs/paper`` with ``--update-docs``, else a new timestamped folder."""
    if args.update_docs:
        return DOCS_PAPER
    if args.out is not None:
        return args.out
    return os.path.join("runs", time.strftime("paper-%Y%m%d-%H%M%S", time.gmtime()))


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    message = missing_extra("plot", "reproduce_paper.py")
    if message is not None:
        raise SystemExit(message)
    args.out = output_folder(args)
    os.makedirs(args.out, exist_ok=True)
    print(f"writing to {args.out}/", flush=True)
    for dist in ("l2", "l2_quadratic", "l2_softmin", "cauchy_schwarz"):  # load the kernels
        for h in (1, 10):
            reproduce("case2", dist, steps=2, horizon=h, n_agents=4)
    reproduce("case2", "l2", steps=2, n_agents=4, gradient="finite_difference", solver="BFGS")
    done: dict[str, list[tuple[Row, PaperResult]]] = {k: [] for k in TABLES}
    skipped: list[str] = []
    for row in ROWS:
        if row.feedback is not None and args.no_feedback:
            skipped.append(row.label)
            continue
        t0 = time.perf_counter()
        res = run_row(row)
        done[row.table].append((row, res))
        print(f"{row.table:6s} {row.label:70s} {time.perf_counter() - t0:6.2f} s", flush=True)
        if row.figure:
            title = f"{TABLES[row.table].split(':')[0]}: {row.label} [{row.source}]"
            snapshot_figure(res, title, os.path.join(args.out, f"snapshots_{row.figure}.png"))
    by_label = {row.label: res for row, res in done["case1"] + done["case2"]}
    mean_response_figure(
        {
            "L2 (+-3, +-3)": by_label["L2, start (+-3, +-3)"],
            "L2 (+-1.5, +-1.5)": by_label["L2, start (+-1.5, +-1.5)"],
            "L2 + quadratic (+-3, +-3)": by_label["L2 + quadratic (H = 1)"],
        },
        os.path.join(args.out, "mean_response_case1_case2.png"),
    )
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    machine = f"{platform.machine()}, {os.cpu_count()} cores"
    parts = [README_HEAD.replace("{when}", when).replace("{machine}", machine)]
    for key, title in TABLES.items():
        parts.append(f"\n## {title}\n\n")
        parts.append(table(done[key], key))
        figs = [r.figure for r, _ in done[key] if r.figure]
        for stem in figs:
            parts.append(f"\n![{stem}](snapshots_{stem}.png)\n")
        if key == "case2":
            parts.append("\n![mean responses](mean_response_case1_case2.png)\n")
    if skipped:
        parts.append("\n**Not run** (`--no-feedback`): " + "; ".join(skipped) + "\n")
    with open(os.path.join(args.out, "README.md"), "w", encoding="utf-8") as fh:
        fh.write("".join(parts))
    print(f"wrote {args.out}/README.md")


if __name__ == "__main__":
    main()
