"""Experiment ``deformation_modes``: the 8 x 8 dissimilarities of Table 1 (paper 6.2).

A cube of edge 2 ([-1, 1]^3, a structured tet mesh, vertex quadrature) is deformed by the
eight synthetic fields of :data:`ddenrich.descriptors.synthetic.TABLE1_MODES` (rest, bent
up, bent down, twisted, tapered, stretched, dented, dented rotated about the normal; the
dent is elongated so that the rotation is visible). At the top centre p = (0, 0, 1) the
deformation descriptor mu_1..mu_N (N = 2, docs/METHOD.md §4) is written in each mode's own
stamping frame B and the pairwise distances are taken
(:func:`ddenrich.descriptors.synthetic.deformation_mode_table`):

* ``"ncc"``, eq. (14): d_u = 1 - <mu, mu'> / (|mu| |mu'|), in [0, 2], with the limits
  of docs/METHOD.md §6.1 (both at rest: 0; exactly one at rest: 1);
* ``"ncc+magnitude"``: sqrt(d_u^2 + d_m^2) with the relative amplitude difference
  d_m = ||mu| - |mu'|| / (|mu| + |mu'|) (docs/METHOD.md §6.1, the amplitude-aware metric).

**Scaling.** The tables this experiment shows are d_u itself (no scaling). The paper's
numbers (its caption says "with sigma_mu = 0.8") use a scaling it does not state; they
look like a constant multiple of d_u. The experiment therefore prints the paper's table
beside ours and the least-squares constant

    c = argmin_c || c d_u - D_paper ||_F = <d_u, D_paper> / <d_u, d_u>

over the 56 off-diagonal entries, with the residual (RMS and relative to ||D_paper||) and
the rank correlation (Spearman) of the off-diagonal entries.

Checks (metrics): the matrix is symmetric with a zero diagonal, "dented" equals "dented
rotated" (entry and rows), and "bent up" against "bent down" is the largest entry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ddenrich.descriptors.synthetic import TABLE1_MODES, deformation_mode_table

from ..scene._schema import in_range, option, positive
from ._figures import figure, save
from ._runner import EXPERIMENTS, Context, Result, Table

__all__ = ["PAPER_TABLE1", "DeformationModesParams", "structure_checks", "fit_scale", "run"]

#: Table 1 of the paper (rows and columns in the order of TABLE1_MODES).
PAPER_TABLE1 = np.array([
    [0.0, 4.1, 4.1, 4.2, 4.1, 5.7, 4.1, 4.1],
    [4.1, 0.0, 8.0, 4.3, 4.2, 6.9, 3.0, 3.0],
    [4.1, 8.0, 0.0, 4.0, 4.2, 4.0, 4.3, 4.3],
    [4.2, 4.3, 4.0, 0.0, 4.2, 7.4, 3.7, 3.7],
    [4.1, 4.2, 4.2, 4.2, 0.0, 5.7, 4.2, 4.2],
    [5.7, 6.9, 4.0, 7.4, 5.7, 0.0, 5.0, 5.0],
    [4.1, 3.0, 4.3, 3.7, 4.2, 5.0, 0.0, 0.0],
    [4.1, 3.0, 4.3, 3.7, 4.2, 5.0, 0.0, 0.0],
])
PAPER_TABLE1.setflags(write=False)

#: Short column labels (1..8 as in the paper).
SHORT = ("rest", "up", "down", "twist", "taper", "stretch", "dent", "dent rot")


@dataclass(frozen=True, kw_only=True)
class DeformationModesParams:
    divisions: int = option(32, doc="tet-mesh cells per edge of the cube of edge 2", check=in_range(4, 128))
    window: float = option(0.25, doc="h, the Gaussian window of the descriptors", unit="length",
                           check=positive)
    amplitude: float = option(0.05, doc="size of every synthetic mode (length, angle or strain; see "
                                        "table1_displacement)", check=positive)
    dent_angle: float = option(30.0, doc="rotation of 'dented rotated' about the normal", unit="degrees",
                               check=in_range(0.0, 360.0))
    order: int = option(2, doc="N_u, highest order of the deformation descriptor", check=in_range(1, 6))
    dpi: int = option(100, doc="resolution of the figure", check=in_range(30, 300))


def structure_checks(D, modes) -> dict:
    """Table 1's structural properties of a distance matrix.

    Parameters
    ----------
    D : ndarray of shape (8, 8)
    modes : sequence of 8 str
        Mode names (``TABLE1_MODES`` order: "bent up", "bent down", "dented",
        "dented rotated" are looked up by name).

    Returns
    -------
    dict
        ``symmetry_error`` max |D - D^T|; ``diagonal_max`` max |diag D|;
        ``dented_vs_rotated`` the entry; ``dented_rows_diff`` max |row(dented) -
        row(dented rotated)| over the other modes; ``bent_up_down`` the entry;
        ``bent_up_down_largest`` whether it is the largest entry (within 1e-12);
        ``largest_pair`` the modes of the largest entry.
    """
    D = np.asarray(D, dtype=np.float64)
    ix = {m: i for i, m in enumerate(modes)}
    up, down, dent, rot = ix["bent up"], ix["bent down"], ix["dented"], ix["dented rotated"]
    others = [i for i in range(len(modes)) if i not in (dent, rot)]
    i, j = np.unravel_index(np.argmax(D), D.shape)
    return {
        "symmetry_error": float(np.abs(D - D.T).max()),
        "diagonal_max": float(np.abs(np.diag(D)).max()),
        "dented_vs_rotated": float(D[dent, rot]),
        "dented_rows_diff": float(np.abs(D[dent, others] - D[rot, others]).max()),
        "bent_up_down": float(D[up, down]),
        "bent_up_down_largest": bool(D[up, down] >= D.max() - 1e-12),
        "largest_pair": f"{modes[min(i, j)]} / {modes[max(i, j)]}",
    }


def fit_scale(D, paper=PAPER_TABLE1) -> dict:
    """Least-squares constant c of ``c D ~ paper`` over the off-diagonal entries.

    Returns
    -------
    dict
        ``c``; ``rms`` the RMS of ``c D - paper``; ``relative`` ``||c D - paper|| / ||paper||``;
        ``spearman`` the rank correlation of the off-diagonal entries; ``max_error`` and
        where it is (``max_error_at``, row and column indices).
    """
    D = np.asarray(D, dtype=np.float64)
    paper = np.asarray(paper, dtype=np.float64)
    off = ~np.eye(D.shape[0], dtype=bool)
    x, y = D[off], paper[off]
    c = float(x @ y / (x @ x)) if x @ x > 0 else 0.0
    r = c * D - paper
    np.fill_diagonal(r, 0.0)
    k = int(np.argmax(np.abs(r)))
    return {
        "c": c,
        "rms": float(np.sqrt(np.mean(r[off] ** 2))),
        "relative": float(np.linalg.norm(r[off]) / np.linalg.norm(y)),
        "spearman": _spearman(x, y),
        "max_error": float(np.abs(r).max()),
        "max_error_at": [int(v) for v in np.unravel_index(k, r.shape)],
    }


def _ranks(v: np.ndarray) -> np.ndarray:
    """Ranks 1..n with ties averaged."""
    order = np.argsort(v, kind="stable")
    ranks = np.empty(len(v))
    sv = v[order]
    i = 0
    while i < len(v):
        j = i
        while j + 1 < len(v) and sv[j + 1] == sv[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    return ranks


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    rx, ry = _ranks(np.round(x, 12)), _ranks(np.round(y, 12))
    rx -= rx.mean()
    ry -= ry.mean()
    den = math.sqrt(float(rx @ rx) * float(ry @ ry))
    return float(rx @ ry / den) if den > 0 else 0.0


def _matrix_table(D, modes, caption, digits=3) -> Table:
    rows = [[f"{i + 1} {m}"] + [round(float(v), digits) for v in D[i]] for i, m in enumerate(modes)]
    return Table(["mode"] + [f"{j + 1}" for j in range(len(modes))], rows, caption=caption)


@EXPERIMENTS.register("deformation_modes", DeformationModesParams,
                      doc="Table 1: 8 x 8 deformation-descriptor distances of synthetic modes on a cube, "
                          "beside the paper's")
def run(params: DeformationModesParams, ctx: Context) -> Result:
    """Compute both tables, compare with the paper, draw the heat maps (module docstring)."""
    kw = dict(divisions=params.divisions, h=params.window, amplitude=params.amplitude,
              dent_angle=math.radians(params.dent_angle), order=params.order)
    ctx.log(f"cube [-1, 1]^3, {params.divisions}^3 x 6 tets, h = {params.window:g}, N_u = {params.order}, "
            f"amplitude {params.amplitude:g}, dent rotated by {params.dent_angle:g} degrees")
    ncc = deformation_mode_table(metric="ncc", **kw)
    mag = deformation_mode_table(metric="ncc+magnitude", **kw)
    modes = tuple(ncc.modes)
    if modes != tuple(TABLE1_MODES):
        raise RuntimeError(f"deformation_mode_table returned modes {modes}, expected {TABLE1_MODES}")
    D, M = np.asarray(ncc.distances), np.asarray(mag.distances)
    checks = structure_checks(D, modes)
    checks_m = structure_checks(M, modes)
    fit = fit_scale(D)
    fit_m = fit_scale(M)
    ctx.log(ncc.format())
    ctx.log(f"best fit to the paper: c = {fit['c']:.3f}, RMS residual {fit['rms']:.3f} "
            f"({fit['relative']:.1%} of the paper's norm), Spearman {fit['spearman']:.3f}")

    metrics = {
        "symmetry_error": checks["symmetry_error"],
        "diagonal_max": checks["diagonal_max"],
        "dented_vs_rotated": checks["dented_vs_rotated"],
        "dented_rows_diff": checks["dented_rows_diff"],
        "bent_up_down": checks["bent_up_down"],
        "bent_up_down_largest": checks["bent_up_down_largest"],
        "paper_fit_c": fit["c"],
        "paper_fit_rms": fit["rms"],
        "paper_fit_relative": fit["relative"],
        "paper_spearman": fit["spearman"],
        "magnitude_symmetry_error": checks_m["symmetry_error"],
        "magnitude_diagonal_max": checks_m["diagonal_max"],
        "magnitude_dented_vs_rotated": checks_m["dented_vs_rotated"],
        "magnitude_bent_up_down_largest": checks_m["bent_up_down_largest"],
        "magnitude_paper_fit_c": fit_m["c"],
        "magnitude_paper_fit_relative": fit_m["relative"],
        "magnitude_paper_spearman": fit_m["spearman"],
    }
    c = fit["c"]
    side = [[f"{i + 1} {m}"] + [f"{c * D[i, j]:.1f} / {PAPER_TABLE1[i, j]:.1f}" for j in range(8)]
            for i, m in enumerate(modes)]
    tables = {
        "du": _matrix_table(D, modes, "Ours, d_u of eq. (14) (metric 'ncc'), unscaled: 0 = same shape, 1 = "
                                      "orthogonal (or exactly one at rest), 2 = opposite fields."),
        "paper": _matrix_table(PAPER_TABLE1, modes, "The paper's Table 1 (scaling not stated; caption: "
                                                    "'d_mu (with sigma_mu = 0.8)').", digits=1),
        "scaled_vs_paper": Table(["mode"] + [f"{j + 1}" for j in range(8)], side,
                                 caption=f"c * d_u (ours, c = {c:.3f} the least-squares fit) / the paper's "
                                         "entry."),
        "ncc_magnitude": _matrix_table(M, modes, "Ours, the amplitude-aware metric 'ncc+magnitude': "
                                                 "sqrt(d_u^2 + d_m^2), d_m = ||mu| - |mu'|| / (|mu| + "
                                                 "|mu'|)."),
        "modes": Table(["mode", "frame rule", "|mu| (ours)"],
                       [[m, r, float(n)] for m, r, n in zip(modes, ncc.rules, ncc.norms)],
                       caption="Per mode: which rule chose the stamping frame's b_x, and the descriptor's "
                               "norm."),
        "checks": Table(["check", "ncc", "ncc+magnitude"],
                        [[k, checks[k], checks_m[k]] for k in checks] +
                        [["paper fit c", fit["c"], fit_m["c"]],
                         ["paper fit RMS residual", fit["rms"], fit_m["rms"]],
                         ["paper fit relative residual", fit["relative"], fit_m["relative"]],
                         ["paper fit largest error (row, col)",
                          f"{fit['max_error']:.2f} at {fit['max_error_at']}",
                          f"{fit_m['max_error']:.2f} at {fit_m['max_error_at']}"],
                         ["Spearman rank correlation with the paper", fit["spearman"], fit_m["spearman"]]],
                        caption="Structural checks of Table 1 and the fit to the paper's numbers."),
    }
    fig = _heatmaps(ctx.path("table1.png"), D, M, c, modes, params.dpi)
    return Result(metrics=metrics, tables=tables, figures={"table1": fig},
                  summary=_summary(checks, checks_m, fit, fit_m, D, modes))


def _heatmaps(path, D, M, c, modes, dpi) -> Path:
    fig = figure(14.5, 4.6, dpi)
    panels = [(D, "ours: d_u (ncc), unscaled", 2.0),
              (PAPER_TABLE1 / c, f"paper's Table 1 / c  (c = {c:.2f})", 2.0),
              (M, "ours: ncc+magnitude", max(2.0, float(M.max())))]
    for k, (A, title, vmax) in enumerate(panels):
        ax = fig.add_subplot(1, 3, k + 1)
        im = ax.imshow(A, cmap="viridis", vmin=0.0, vmax=vmax)
        for i in range(8):
            for j in range(8):
                ax.text(j, i, f"{A[i, j]:.2f}", ha="center", va="center", fontsize=6.5,
                        color="white" if A[i, j] < 0.6 * vmax else "black")
        ax.set_xticks(range(8), [f"{j + 1}" for j in range(8)], fontsize=8)
        ax.set_yticks(range(8), [f"{i + 1} {SHORT[i]}" for i in range(8)], fontsize=8)
        ax.set_title(title, fontsize=10)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03)
    fig.suptitle("Table 1: deformation-descriptor dissimilarities at the top centre of a cube of edge 2",
                 fontsize=11)
    return save(fig, path)


def _summary(checks, checks_m, fit, fit_m, D, modes) -> str:
    ok = (checks["symmetry_error"] < 1e-12 and checks["diagonal_max"] < 1e-12
          and checks["dented_vs_rotated"] < 1e-6
          and checks["bent_up_down_largest"])
    head = ("The tables show **d_u itself, unscaled** (eq. 14, in [0, 2]); the paper's Table 1 is printed "
            f"beside it with the least-squares constant c = {fit['c']:.2f} (||c d_u - paper|| is "
            f"{fit['relative']:.0%} of the paper's norm, RMS {fit['rms']:.2f}; rank correlation "
            f"{fit['spearman']:.2f}). Structure: symmetric (max |D - D^T| = {checks['symmetry_error']:.1e}), "
            f"zero diagonal, dented = dented rotated (d_u = {checks['dented_vs_rotated']:.1e}, rows differ "
            f"by at most {checks['dented_rows_diff']:.1e}), and bent up vs bent down is the largest entry "
            f"(d_u = {checks['bent_up_down']:.3f}): "
            + ("all four of the paper's properties hold." if ok
               else "**not all of the paper's properties hold.**"))
    return head

