"""The simulated D-matrix: for every (fault, residual), the steady-window effect and a 0/1 entry.

Inputs are plain arrays of residual runs, shape ``(runs, residuals, samples)``, on one time base:
one block per fault case, the NF block with the same seed (common random numbers: run ``r`` of a
fault and of NF see the same reference and noise) and an independent NF reference block (another
seed) against which the NF row itself is tested, so that the NF row can fail.

For residual ``j`` and run ``r`` let ``m[r, j]`` be the mean over the steady window. Then

- ``delta``   Δ = mean_r(m_fault[r] − m_NF[r]) (paired by run; for the NF row, the difference of
  the NF reference block's and the NF block's means, unpaired)
- ``sd_rr``   the NF run-to-run standard deviation of ``m`` (ddof 1)
- ``sigma_s`` the NF per-sample standard deviation over all window samples of all runs (ddof 1):
  the spread a per-sample threshold faces
- ``z_rr = Δ / sd_rr`` and ``z_ps = Δ / sigma_s``

**The rule** (feasibility-dmatrix.md §1 rule B, fixed before comparing with Table 2): the entry is
1 when ``|z_rr| ≥ 3`` (the shift stands 3 run-to-run standard deviations clear of NF: statistically
significant for a single run, not only for the average of many) **and** ``|z_ps| ≥ 0.2`` (a
practical floor: at 0.2 per-sample σ a 30-sample moving mean moves by about 1.1 of its own σ).

The per-run detection probability ``p_detect`` is that of a detector on the window mean alone:
alarm when ``|m − μ_NF| > z_{1−α/2} · sd_rr`` with α the stated false-alarm level (Gaussian
window means: each is an average of thousands of samples). For the NF row it is the false-alarm
rate measured on the independent NF block. ``auc`` is the single-residual per-sample AUC of
``|r − μ_NF|`` under the fault against the independent NF block (0.5: no reaction).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ehafdi.errors import ConfigError
from ehafdi.paper import RESIDUALS, TABLE2

__all__ = [
    "PAPER_RESIDUALS",
    "PAPER_TABLE2",
    "DMatrix",
    "DMatrixRule",
    "agreement",
    "compute_dmatrix",
    "per_sample_auc",
    "window_means",
]


@dataclass(frozen=True)
class DMatrixRule:
    """The stated 0/1 rule and the detector's false-alarm level."""

    z_rr_min: float = 3.0  # |Δ| ≥ 3 NF run-to-run sd of the window mean (significance)
    z_ps_min: float = 0.2  # |Δ| ≥ 0.2 NF per-sample σ (practical floor)
    alpha: float = 0.05  # false-alarm level of the per-run window-mean detector (two-sided)

    def __post_init__(self) -> None:
        if not (self.z_rr_min > 0 and self.z_ps_min >= 0):
            raise ConfigError("D-matrix rule: z_rr_min must be > 0 and z_ps_min >= 0")
        if not (0.0 < self.alpha < 1.0):
            raise ConfigError(f"D-matrix rule: alpha must lie in (0, 1), got {self.alpha!r}")

    def describe(self) -> str:
        """The rule in words (printed under the table)."""
        return (
            f"1 when |Δ| ≥ {self.z_rr_min:g}·sd_rr (NF run-to-run sd of the window mean) and "
            f"|Δ| ≥ {self.z_ps_min:g}·σ_s (NF per-sample σ); P_D per run at P_FA = {self.alpha:g}"
        )


@dataclass(frozen=True)
class DMatrix:
    """A D-matrix with its effect sizes. Row ``i`` is ``faults[i]``; the last row is ``"NF"``.

    Arrays have shape ``(len(faults), len(residuals))`` unless stated.
    """

    faults: tuple[str, ...]  # row labels, fault codes then "NF"
    cases: tuple[str, ...]  # case labels ("F1=+0.11", ..., "NF")
    residuals: tuple[str, ...]
    matrix: np.ndarray  # 0/1 int
    delta: np.ndarray  # Δ in the residual's units
    z_rr: np.ndarray
    z_ps: np.ndarray
    p_detect: np.ndarray  # per-run detection probability (false-alarm rate on the NF row)
    p_lo: np.ndarray  # 95 % Wilson interval of p_detect over runs
    p_hi: np.ndarray
    auc: np.ndarray
    sd_rr: np.ndarray  # (residuals,)
    sigma_s: np.ndarray  # (residuals,)
    nf_mean: np.ndarray  # (residuals,) μ_NF, mean of the NF window means
    n_runs: int
    window: tuple[float, float]  # steady window [s], half-open
    rule: DMatrixRule = field(default_factory=DMatrixRule)

    @property
    def fault_rows(self) -> np.ndarray:
        """The 0/1 rows of the faults (without NF), shape ``(n_faults, n_residuals)``."""
        return self.matrix[:-1]

    @property
    def nf_row(self) -> np.ndarray:
        """The NF row (0/1), shape ``(n_residuals,)``."""
        return self.matrix[-1]

    @property
    def non_isolable(self) -> list[list[str]]:
        """Groups of faults with identical 0/1 rows (two or more faults each)."""
        groups: dict[tuple[int, ...], list[str]] = {}
        for name, row in zip(self.faults[:-1], self.fault_rows, strict=True):
            groups.setdefault(tuple(int(v) for v in row), []).append(name)
        return [g for g in groups.values() if len(g) > 1]

    def sensitivity(self) -> dict[str, dict[str, float]]:
        """``{fault: {residual: auc}}`` for the isolation-logic tie-break."""
        return {
            f: {r: float(self.auc[i, j]) for j, r in enumerate(self.residuals)}
            for i, f in enumerate(self.faults[:-1])
        }

    def entry(self, fault: str, residual: str) -> int:
        """The 0/1 entry of one cell."""
        return int(self.matrix[self.faults.index(fault), self.residuals.index(residual)])

    def to_json(self) -> dict:
        """JSON-ready dict with ``faults``, ``residuals``, ``matrix``, ``effect``, ``non_isolable``."""

        def f(a: np.ndarray) -> list:
            return [[_num(v) for v in row] for row in a]

        return {
            "faults": list(self.faults),
            "cases": list(self.cases),
            "residuals": list(self.residuals),
            "matrix": [[int(v) for v in row] for row in self.matrix],
            "effect": {
                "delta": f(self.delta),
                "z_rr": f(self.z_rr),
                "z_ps": f(self.z_ps),
                "p_detect": f(self.p_detect),
                "p_detect_lo": f(self.p_lo),
                "p_detect_hi": f(self.p_hi),
                "auc": f(self.auc),
            },
            "nf_scale": {
                "sd_rr": [_num(v) for v in self.sd_rr],
                "sigma_s": [_num(v) for v in self.sigma_s],
                "mean": [_num(v) for v in self.nf_mean],
            },
            "non_isolable": self.non_isolable,
            "runs": self.n_runs,
            "window": list(self.window),
            "rule": {
                "z_rr_min": self.rule.z_rr_min,
                "z_ps_min": self.rule.z_ps_min,
                "alpha": self.rule.alpha,
                "text": self.rule.describe(),
            },
        }


def _num(v: float) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def window_means(values: np.ndarray, window: slice) -> np.ndarray:
    """Per-run, per-residual mean over ``window``: ``(runs, residuals, samples)`` → ``(runs, residuals)``."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 3:
        raise ConfigError(
            f"residual block must have shape (runs, residuals, samples), got {v.shape}"
        )
    w = v[:, :, window]
    if w.shape[-1] == 0:
        raise ConfigError(f"steady window {window} holds no samples")
    return w.mean(axis=-1)


def per_sample_auc(fault: np.ndarray, nf: np.ndarray) -> float:
    """P(X > Y) + ½·P(X = Y) for X drawn from ``fault`` and Y from ``nf`` (Mann–Whitney AUC).

    Both are 1-D arrays of samples. Computed by sorting ``nf`` once and counting with
    ``searchsorted`` (exact, O((n + m) log m)).
    """
    x = np.asarray(fault, dtype=np.float64).ravel()
    y = np.sort(np.asarray(nf, dtype=np.float64).ravel())
    if x.size == 0 or y.size == 0:
        raise ConfigError("AUC needs samples in both groups")
    below = np.searchsorted(y, x, side="left")  # count of y < x
    upto = np.searchsorted(y, x, side="right")  # count of y <= x
    return float((below.sum() + 0.5 * (upto - below).sum()) / (x.size * y.size))


def compute_dmatrix(
    faults: Sequence[str],
    fault_blocks: Sequence[np.ndarray],
    nf: np.ndarray,
    nf_ref: np.ndarray,
    residuals: Sequence[str],
    window: slice,
    *,
    cases: Sequence[str] | None = None,
    window_s: tuple[float, float] = (float("nan"), float("nan")),
    rule: DMatrixRule | None = None,
) -> DMatrix:
    """Effects and 0/1 entries of every (fault, residual) pair.

    Parameters
    ----------
    faults
        Row names (fault codes), one per block.
    fault_blocks
        One residual block per fault, shape ``(runs, residuals, samples)``, runs paired with ``nf``.
    nf
        NF block with the same seed and runs as the fault blocks, same shape.
    nf_ref
        An independent NF block (another seed), shape ``(runs', residuals, samples)``.
    residuals
        Column names.
    window
        Sample slice of the steady window.
    cases, window_s
        Case labels and the window in seconds, carried into the result for reports.
    rule
        The 0/1 rule (default :class:`DMatrixRule`).

    Returns
    -------
    DMatrix
        Rows ``faults`` then ``"NF"``.
    """
    from scipy.special import ndtri  # norm.isf(q) = -ndtri(q), without importing scipy.stats

    from ehafdi.analysis.intervals import binomial_interval

    rule = rule or DMatrixRule()
    residuals = tuple(residuals)
    faults = tuple(faults)
    if len(fault_blocks) != len(faults):
        raise ConfigError(f"{len(faults)} fault names but {len(fault_blocks)} residual blocks")
    if "NF" in faults:
        raise ConfigError("fault rows must not include 'NF' (the NF row is added)")
    nf = np.asarray(nf, dtype=np.float64)
    nf_ref = np.asarray(nf_ref, dtype=np.float64)
    n_runs, n_res = nf.shape[0], nf.shape[1]
    if n_res != len(residuals) or nf_ref.shape[1:] != nf.shape[1:]:
        raise ConfigError(
            f"NF blocks of shapes {nf.shape} and {nf_ref.shape} do not match {n_res} residuals"
        )
    if n_runs < 2 or nf_ref.shape[0] < 2:
        raise ConfigError("the D-matrix needs at least 2 runs per case (a run-to-run sd)")
    for name, b in zip(faults, fault_blocks, strict=True):
        if np.shape(b) != nf.shape:
            raise ConfigError(
                f"residual block of {name} has shape {np.shape(b)}, NF has {nf.shape}"
            )

    m_nf = window_means(nf, window)
    m_ref = window_means(nf_ref, window)
    mu = m_nf.mean(axis=0)
    sd_rr = m_nf.std(axis=0, ddof=1)
    w_nf = nf[:, :, window]
    sigma_s = np.moveaxis(w_nf, 1, 0).reshape(n_res, -1).std(axis=1, ddof=1)
    # two-sided window-mean detector at false-alarm level α (Gaussian window means)
    thr = -ndtri(rule.alpha / 2.0) * sd_rr
    # |r − μ_NF| of the independent NF block: the "no fault" population for the AUCs
    ref_dev = np.abs(nf_ref[:, :, window] - mu[None, :, None])

    n_rows = len(faults) + 1
    delta = np.empty((n_rows, n_res))
    hits = np.empty((n_rows, n_res), dtype=np.int64)
    auc = np.empty((n_rows, n_res))
    for i, b in enumerate(fault_blocks):
        blk = np.asarray(b, dtype=np.float64)
        m_f = window_means(blk, window)
        delta[i] = (m_f - m_nf).mean(axis=0)  # paired by run (CRN)
        hits[i] = (np.abs(m_f - mu) > thr).sum(axis=0)
        dev = np.abs(blk[:, :, window] - mu[None, :, None])
        for j in range(n_res):
            auc[i, j] = per_sample_auc(dev[:, j], ref_dev[:, j])
    # the NF row: the independent block against the NF block (unpaired; it can fail)
    delta[-1] = m_ref.mean(axis=0) - mu
    hits[-1] = (np.abs(m_ref - mu) > thr).sum(axis=0)
    own_dev = np.abs(w_nf - mu[None, :, None])
    for j in range(n_res):
        auc[-1, j] = per_sample_auc(ref_dev[:, j], own_dev[:, j])

    with np.errstate(divide="ignore", invalid="ignore"):
        z_rr = np.where(
            sd_rr > 0, delta / sd_rr, np.where(delta == 0, 0.0, np.inf * np.sign(delta))
        )
        z_ps = np.where(
            sigma_s > 0, delta / sigma_s, np.where(delta == 0, 0.0, np.inf * np.sign(delta))
        )
    matrix = ((np.abs(z_rr) >= rule.z_rr_min) & (np.abs(z_ps) >= rule.z_ps_min)).astype(np.int64)

    n_f = n_runs
    iv = binomial_interval(hits[:-1], n_f) if len(faults) else None
    iv_nf = binomial_interval(hits[-1:], nf_ref.shape[0])
    p_detect = np.vstack([iv.estimate if iv else np.empty((0, n_res)), iv_nf.estimate])
    p_lo = np.vstack([iv.lo if iv else np.empty((0, n_res)), iv_nf.lo])
    p_hi = np.vstack([iv.hi if iv else np.empty((0, n_res)), iv_nf.hi])
    return DMatrix(
        faults=(*faults, "NF"),
        cases=(*(cases or faults), "NF"),
        residuals=residuals,
        matrix=matrix,
        delta=delta,
        z_rr=z_rr,
        z_ps=z_ps,
        p_detect=p_detect,
        p_lo=p_lo,
        p_hi=p_hi,
        auc=auc,
        sd_rr=sd_rr,
        sigma_s=sigma_s,
        nf_mean=mu,
        n_runs=n_runs,
        window=window_s,
        rule=rule,
    )


def agreement(
    dm: DMatrix, reference: Mapping[str, Sequence[int]], residuals: Sequence[str]
) -> tuple[int, int, list[tuple[str, str, int, int]]]:
    """Cells agreeing with a reference matrix (e.g. the paper's Table 2).

    Returns ``(agreeing, compared, differing)`` with ``differing`` a list of
    ``(fault, residual, ours, reference)``; only rows and residuals present in both count.
    """
    agree = total = 0
    diff = []
    for f, row in reference.items():
        if f not in dm.faults:
            continue
        for r, ref in zip(residuals, row, strict=True):
            if r not in dm.residuals:
                continue
            ours = dm.entry(f, r)
            total += 1
            if ours == int(ref):
                agree += 1
            else:
                diff.append((f, r, ours, int(ref)))
    return agree, total, diff


PAPER_RESIDUALS = RESIDUALS  # the paper's residual names and Table 2 live in ehafdi.paper
PAPER_TABLE2 = TABLE2
