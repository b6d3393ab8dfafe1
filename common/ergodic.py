"""Ergodic metric on a 2-D box, shared by the coarse and the fine planner.

Implements the ergodic metric of the BL-ETO paper (Sec. III-A, Eq. 3),

    E(x, Phi) = sum_k Lambda_k (c_k - phi_k)^2,
    c_k   = 1/T sum_t F_k(g(x_t)),            (trajectory coefficients)
    phi_k = int_W Phi(w) F_k(w) dw,           (map coefficients)

with the cosine basis F_k(w) = prod_i cos(k_i pi (w_i - a_i) / L_i) / h_k over the box
W = [a_0, a_0 + L_0] x [a_1, a_1 + L_1] and the Sobolev weights of Mathew & Mezic,
Lambda_k = (1 + |k|^2)^(-(v + 1) / 2) with v = 2 dimensions, i.e. exponent -1.5.

Normaliser h_k (precise definition used here):

    h_k = sqrt( 1/|W| int_W prod_i cos^2(k_i pi (w_i - a_i) / L_i) dw )
        = prod_i (1 if k_i == 0 else sqrt(1/2)),

the root-mean-square of the unnormalised basis over the box, so that
1/|W| int_W F_k^2 dw = 1 for every k. This is the L2 norm of the unnormalised basis on the
box rescaled to unit volume. With it F_0 = 1, phi_0 = c_0 = 1, and E does not depend on the
units of the box (metres for the rover, radians for the mast), which keeps the two NLPs
equally well scaled.
Note: the paper cites [7350162] for h_k without a formula; the unscaled L2 norm would make E
scale with 1/|W| (1e-4 for the 100 m square), badly scaled for IPOPT.

Maps are grids of cells; phi_k uses cell-centre quadrature: with p_ij the probability mass of
cell (i, j) (sum 1), Phi = p_ij / cell area inside the cell and phi_k = sum_ij p_ij F_k(w_ij).
On a uniform map this gives phi_k = 0 exactly for every k != 0 with k_i < 2 N_i.

Everything is separable: cos(kappa_0 w_0) and cos(kappa_1 w_1) are computed per axis and
combined with one matrix product (`C_0^T @ p @ C_1` for maps, `C_0^T @ C_1` for
trajectories), never with per-cell or per-mode loops.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TypeVar

import casadi as ca
import numpy as np

#: Sobolev exponent -(v + 1) / 2 for v = 2 dimensions (Mathew & Mezic 2011).
SOBOLEV_EXPONENT = -1.5


@dataclass(frozen=True)
class Basis:
    """Cosine Fourier basis on the box [a_0, a_0 + L_0] x [a_1, a_1 + L_1].

    Build with `Basis.for_box`. Units of `lower` and `lengths` are those of the exploration
    space (e.g. [m] or [rad]).

    Attributes:
        lower: box origin a, shape (2,) [box units]
        lengths: box side lengths L, shape (2,) [box units]
        k_0, k_1: integer mode indices per axis, shapes (K_0,), (K_1,)
        kappa_0, kappa_1: wave numbers k_i pi / L_i per axis [1/box units]
        h_k: normalisers, shape (K_0, K_1)
        lambda_k: metric weights Lambda_k, shape (K_0, K_1)
    """

    lower: np.ndarray
    lengths: np.ndarray
    k_0: np.ndarray
    k_1: np.ndarray
    kappa_0: np.ndarray
    kappa_1: np.ndarray
    h_k: np.ndarray
    lambda_k: np.ndarray

    @classmethod
    def for_box(
        cls,
        lengths: tuple[float, float],
        n_modes: tuple[int, int] | int,
        lower: tuple[float, float] = (0.0, 0.0),
    ) -> Basis:
        """Basis with modes k_i = 0 .. n_modes_i - 1 on the given box.

        Args:
            lengths: box side lengths (L_0, L_1) [box units], positive
            n_modes: number of modes per axis (K_0, K_1), or one number for both
            lower: box origin (a_0, a_1) [box units]
        """
        if isinstance(n_modes, int):
            n_modes = (n_modes, n_modes)
        lengths_a = np.asarray(lengths, dtype=float)
        if lengths_a.shape != (2,) or np.any(lengths_a <= 0):
            raise ValueError(f"box lengths must be two positive numbers, got {lengths}")
        if len(n_modes) != 2 or min(n_modes) < 1:
            raise ValueError(f"n_modes must be two integers >= 1, got {n_modes}")
        k_0 = np.arange(n_modes[0])
        k_1 = np.arange(n_modes[1])
        # h_k: RMS of prod_i cos(k_i pi w_i / L_i) over the box (module docstring).
        h_0 = np.where(k_0 == 0, 1.0, np.sqrt(0.5))
        h_1 = np.where(k_1 == 0, 1.0, np.sqrt(0.5))
        h_k = np.outer(h_0, h_1)
        # Lambda_k = (1 + |k|^2)^(-(v+1)/2), v = 2 (Eq. 3 weights, Mathew & Mezic).
        k_sq = k_0[:, None] ** 2 + k_1[None, :] ** 2
        lambda_k = (1.0 + k_sq) ** SOBOLEV_EXPONENT
        return cls(
            lower=np.asarray(lower, dtype=float),
            lengths=lengths_a,
            k_0=k_0,
            k_1=k_1,
            kappa_0=k_0 * np.pi / lengths_a[0],
            kappa_1=k_1 * np.pi / lengths_a[1],
            h_k=h_k,
            lambda_k=lambda_k,
        )

    @property
    def n_modes(self) -> tuple[int, int]:
        """Number of modes per axis (K_0, K_1)."""
        return (len(self.k_0), len(self.k_1))

    def basis_functions(self, points: np.ndarray) -> np.ndarray:
        """F_k at each point, shape (N, K_0, K_1); for tests and plots, not hot paths.

        Args:
            points: (N, 2) points in the box [box units]
        """
        c_0, c_1 = cos_features(self, points)
        return c_0[:, :, None] * c_1[:, None, :] / self.h_k


def validate_map(arr: object, shape: tuple[int, int]) -> np.ndarray:
    """Check an information map and return it normalised to a probability grid (sum 1).

    Zero cells are allowed, negative, NaN and infinite cells are not, and the sum must be
    positive.

    Args:
        arr: the candidate map (anything numpy can turn into a float array)
        shape: the required shape, e.g. (100, 100) for Phi_c, (270, 180) for Phi_f

    Returns:
        float64 array of `shape`, non-negative, summing to 1.

    Raises:
        ValueError: with a one-line reason when the map is unusable.
    """
    try:
        a = np.asarray(arr, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"map is not a numeric array ({exc})") from exc
    if a.shape != tuple(shape):
        raise ValueError(f"map has shape {a.shape}, expected {tuple(shape)}")
    if np.isnan(a).any():
        raise ValueError(f"map contains {int(np.isnan(a).sum())} NaN cell(s)")
    if np.isinf(a).any():
        raise ValueError(f"map contains {int(np.isinf(a).sum())} infinite cell(s)")
    if (a < 0).any():
        raise ValueError(f"map contains {int((a < 0).sum())} negative cell(s), min {a.min():g}")
    total = a.sum()
    if not np.isfinite(total):
        raise ValueError("map sum overflows")
    if total <= 0:
        raise ValueError("map is all zero")
    return a / total


def validate_points(points: object, what: str = "visited") -> np.ndarray:
    """Points held fixed in c_k (a planner's ``visited``): None or empty -> (0, 2).

    Raises:
        ValueError: not a finite (n, 2) array; the message starts with ``what``.
    """
    a = np.zeros((0, 2)) if points is None else np.asarray(points, dtype=float)
    if a.size == 0:
        return np.zeros((0, 2))
    if a.ndim != 2 or a.shape[1] != 2 or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be finite (n, 2) points, got shape {a.shape}")
    return a


def cell_centres(basis: Basis, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centre coordinates per axis of a grid of `shape` covering the basis box.

    Cell i of axis d covers [a_d + i L_d / N_d, a_d + (i + 1) L_d / N_d) (docs/conventions.md).

    Returns:
        (w_0, w_1): shapes (N_0,), (N_1,) [box units]
    """
    n_0, n_1 = shape
    w_0 = basis.lower[0] + (np.arange(n_0) + 0.5) * basis.lengths[0] / n_0
    w_1 = basis.lower[1] + (np.arange(n_1) + 0.5) * basis.lengths[1] / n_1
    return w_0, w_1


def map_coefficients(basis: Basis, p: np.ndarray) -> np.ndarray:
    """phi_k = int_W Phi(w) F_k(w) dw by cell-centre quadrature (Eq. 3).

    Args:
        p: probability grid (N_0, N_1) summing to 1, e.g. from `validate_map`; cell (i, j)
            covers the i-th / j-th slice of the box along each axis.

    Returns:
        phi_k, shape (K_0, K_1)
    """
    w_0, w_1 = cell_centres(basis, p.shape)
    c_0 = np.cos(np.outer(w_0 - basis.lower[0], basis.kappa_0))  # (N_0, K_0)
    c_1 = np.cos(np.outer(w_1 - basis.lower[1], basis.kappa_1))  # (N_1, K_1)
    # Separable quadrature: sum_ij p_ij cos(kappa_0 w_0i) cos(kappa_1 w_1j) / h_k.
    return (c_0.T @ p @ c_1) / basis.h_k


def footprint_gain(basis: Basis, radius: float) -> np.ndarray:
    """G_k: what a sensor footprint of ``radius`` [box units] does to each mode.

    A sensor that sees the ground within ``radius`` of the trajectory turns the trajectory's
    time average into its convolution with the footprint; a convolution with an isotropic
    kernel multiplies the coefficient of cos(kappa_0 w_0) cos(kappa_1 w_1) by the kernel's
    Fourier transform at q = |(kappa_0, kappa_1)| (away from the box's edges, where the cosine
    basis reflects). The kernel here is the Gaussian with the second moment of a uniform disk
    of that radius (std radius / 2), G_k = exp(-q^2 radius^2 / 8): positive for every mode, so
    E_G = sum_k Lambda_k (G_k c_k - phi_k)^2 = sum_k (Lambda_k G_k^2) (c_k - phi_k / G_k)^2 is
    the plain metric with weights Lambda_k G_k^2 against phi_k / G_k (the disk's own
    transform, 2 J_1(q r) / (q r), has zeros there). radius 0 gives G_k = 1 (Eq. 3).

    Returns:
        G_k, shape (K_0, K_1), in (0, 1]
    """
    if radius < 0 or not np.isfinite(radius):
        raise ValueError(f"footprint radius must be finite and >= 0, got {radius}")
    q2 = basis.kappa_0[:, None] ** 2 + basis.kappa_1[None, :] ** 2
    return np.exp(-q2 * radius**2 / 8.0)


def with_footprint(basis: Basis, radius: float) -> tuple[Basis, np.ndarray]:
    """The basis whose plain metric is the footprint metric E_G (`footprint_gain`), and G_k:
    weights Lambda_k G_k^2; a target phi_k becomes phi_k / G_k."""
    gain = footprint_gain(basis, radius)
    return replace(basis, lambda_k=basis.lambda_k * gain**2), gain


def cos_features(basis: Basis, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis cosines cos(kappa_i (w_i - a_i)) of trajectory points.

    Args:
        points: (T, 2) points [box units]

    Returns:
        (C_0, C_1): shapes (T, K_0), (T, K_1)
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    c_0 = np.cos(np.outer(pts[:, 0] - basis.lower[0], basis.kappa_0))
    c_1 = np.cos(np.outer(pts[:, 1] - basis.lower[1], basis.kappa_1))
    return c_0, c_1


def trajectory_coefficients(
    basis: Basis,
    points: np.ndarray,
    weight: float | None = None,
    c_offset: np.ndarray | float = 0.0,
) -> np.ndarray:
    """c_k = c_offset + weight * sum_t F_k(w_t)  (Eq. 3 with weight = 1/T, c_offset = 0).

    The offset and weight let a planner keep points already visited fixed: with n_fixed
    visited points and T new ones, weight = 1 / (n_fixed + T) and c_offset = the visited
    points' sum of F_k times the same weight.

    Args:
        points: (T, 2) trajectory points g(x_t) [box units]
        weight: time weight of each point, default 1/T
        c_offset: constant added to every coefficient, scalar or (K_0, K_1)

    Returns:
        c_k, shape (K_0, K_1)
    """
    c_0, c_1 = cos_features(basis, points)
    if weight is None:
        weight = 1.0 / c_0.shape[0]
    return c_offset + weight * (c_0.T @ c_1) / basis.h_k


def ergodic_metric(
    basis: Basis,
    points: np.ndarray,
    phi_k: np.ndarray,
    weight: float | None = None,
    c_offset: np.ndarray | float = 0.0,
) -> float:
    """E = sum_k Lambda_k (c_k - phi_k)^2 (Eq. 3). Arguments as `trajectory_coefficients`."""
    c_k = trajectory_coefficients(basis, points, weight, c_offset)
    return coefficient_metric(basis, c_k, phi_k)


def coefficient_metric(basis: Basis, c_k: np.ndarray, phi_k: np.ndarray) -> float:
    """E = sum_k Lambda_k (c_k - phi_k)^2 (Eq. 3) of given trajectory coefficients c_k."""
    return float(np.sum(basis.lambda_k * (c_k - phi_k) ** 2))


def ergodic_metric_gradient(
    basis: Basis,
    points: np.ndarray,
    phi_k: np.ndarray,
    weight: float | None = None,
    c_offset: np.ndarray | float = 0.0,
) -> tuple[float, np.ndarray]:
    """E and its analytic gradient dE/dw_t with respect to every point.

    dE/dw_t0 = sum_k 2 Lambda_k (c_k - phi_k) * weight * (-kappa_0 sin(kappa_0 w_t0))
               * cos(kappa_1 w_t1) / h_k, and symmetrically for axis 1.

    Returns:
        (E, grad) with grad of shape (T, 2) [1/box units]
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    d_0 = pts[:, 0] - basis.lower[0]
    d_1 = pts[:, 1] - basis.lower[1]
    c_0 = np.cos(np.outer(d_0, basis.kappa_0))
    c_1 = np.cos(np.outer(d_1, basis.kappa_1))
    if weight is None:
        weight = 1.0 / len(pts)
    c_k = c_offset + weight * (c_0.T @ c_1) / basis.h_k
    residual = c_k - phi_k
    energy = float(np.sum(basis.lambda_k * residual**2))
    a = 2.0 * weight * basis.lambda_k * residual / basis.h_k  # (K_0, K_1)
    ds_0 = -np.sin(np.outer(d_0, basis.kappa_0)) * basis.kappa_0  # d cos / d w_0, (T, K_0)
    ds_1 = -np.sin(np.outer(d_1, basis.kappa_1)) * basis.kappa_1
    grad = np.empty_like(pts)
    grad[:, 0] = np.einsum("tk,kl,tl->t", ds_0, a, c_1)
    grad[:, 1] = np.einsum("tk,kl,tl->t", c_0, a, ds_1)
    return energy, grad


def ergodic_metric_hessian(
    basis: Basis,
    points: np.ndarray,
    phi_k: np.ndarray,
    weight: float | None = None,
    c_offset: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Analytic Hessian d^2E/dw^2 with respect to every point coordinate.

    With c_k = c_offset + weight sum_t F_k(w_t) and r_k = c_k - phi_k,

        d^2E/dw dw' = sum_k 2 Lambda_k (dc_k/dw)(dc_k/dw') + 2 Lambda_k r_k d^2c_k/dw dw'.

    The first (Gauss-Newton) term is dense, J^T J with J_k,(t,i) = sqrt(2 Lambda_k) dc_k/dw_ti
    built separably; the second couples only the two coordinates of the same point.

    Returns:
        (2T, 2T) symmetric matrix; row/column 2t + i is coordinate i of point t [1/box units^2]
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    n = len(pts)
    if weight is None:
        weight = 1.0 / n
    d_0 = pts[:, 0] - basis.lower[0]
    d_1 = pts[:, 1] - basis.lower[1]
    a_0 = np.outer(d_0, basis.kappa_0)
    a_1 = np.outer(d_1, basis.kappa_1)
    c_0, c_1 = np.cos(a_0), np.cos(a_1)
    ds_0 = -np.sin(a_0) * basis.kappa_0
    ds_1 = -np.sin(a_1) * basis.kappa_1
    residual = c_offset + weight * (c_0.T @ c_1) / basis.h_k - phi_k
    n_k = basis.h_k.size
    scale = (weight * np.sqrt(2.0 * basis.lambda_k) / basis.h_k).ravel()
    jac: np.ndarray
    jac = np.empty((n, 2, n_k))  # Khatri-Rao rows: (t, i) -> sqrt(2 Lambda_k) dc_k/dw_ti
    jac[:, 0] = (ds_0[:, :, None] * c_1[:, None, :]).reshape(n, n_k) * scale
    jac[:, 1] = (c_0[:, :, None] * ds_1[:, None, :]).reshape(n, n_k) * scale
    jac = jac.reshape(2 * n, n_k)
    hess = jac @ jac.T
    a = 2.0 * weight * basis.lambda_k * residual / basis.h_k
    dd_0 = -c_0 * basis.kappa_0**2
    dd_1 = -c_1 * basis.kappa_1**2
    i = 2 * np.arange(n)
    hess[i, i] += np.sum((dd_0 @ a) * c_1, axis=1)
    hess[i + 1, i + 1] += np.sum((c_0 @ a) * dd_1, axis=1)
    cross = np.sum((ds_0 @ a) * ds_1, axis=1)
    hess[i, i + 1] += cross
    hess[i + 1, i] += cross
    return hess


# --- CasADi (symbolic) versions, used to build the NLPs -------------------------------------

#: A CasADi symbolic matrix: SX or MX, one kind throughout an expression (they do not mix).
Sym = TypeVar("Sym", ca.SX, ca.MX)


def trajectory_coefficients_casadi(
    basis: Basis,
    w_0: Sym,
    w_1: Sym,
    weight: float | Sym | None = None,
    c_offset: Sym | float = 0.0,
) -> Sym:
    """Symbolic c_k (K_0 x K_1), separable: c_offset + weight * C_0^T C_1 / h_k.

    Args:
        w_0, w_1: column vectors (T x 1) of the points' coordinates [box units]
        weight: per-point weight, default 1/T
        c_offset: constant (K_0 x K_1) or scalar added to c_k
    """
    n = w_0.shape[0]
    if weight is None:
        weight = 1.0 / n
    c_0 = ca.cos(ca.mtimes(w_0 - basis.lower[0], ca.DM(basis.kappa_0).T))  # T x K_0
    c_1 = ca.cos(ca.mtimes(w_1 - basis.lower[1], ca.DM(basis.kappa_1).T))  # T x K_1
    return c_offset + weight * ca.mtimes(c_0.T, c_1) / ca.DM(basis.h_k)


def ergodic_metric_casadi(
    basis: Basis,
    w_0: Sym,
    w_1: Sym,
    phi_k: Sym | np.ndarray,
    weight: float | Sym | None = None,
    c_offset: Sym | float = 0.0,
) -> Sym:
    """Symbolic E = sum_k Lambda_k (c_k - phi_k)^2 (Eq. 3); phi_k is K_0 x K_1."""
    c_k = trajectory_coefficients_casadi(basis, w_0, w_1, weight, c_offset)
    residual = c_k - phi_k
    return ca.sum1(ca.sum2(ca.DM(basis.lambda_k) * residual**2))


class ErgodicHessianCallback(ca.Callback):
    """d^2E/dw^2 of T points as a CasADi function, scattered into an NLP's upper triangle.

    CasADi's own second derivatives of E cost O((2T)^2 K) scalar instructions (~1e6 for
    T = 48, 10 x 10 modes, ~2 ms per evaluation); this evaluates `ergodic_metric_hessian`
    with numpy (~0.1 ms) through the zero-copy buffer interface. Inputs: w_0 (T x 1),
    w_1 (T x 1), phi_k (K_0 x K_1); output: an n_x x n_x sparse matrix holding the upper
    triangle of the Hessian at the decision-vector indices of the points.

    Keep a reference to the object as long as any Function using it lives.
    """

    def __init__(
        self,
        name: str,
        basis: Basis,
        index: np.ndarray,
        n_x: int,
        weight: float | None = None,
    ) -> None:
        """
        Args:
            name: CasADi function name
            basis: the cosine basis
            index: (T, 2) int, index[t, i] = position of coordinate i of point t in the
                NLP decision vector
            n_x: length of the decision vector
            weight: per-point weight of c_k, default 1/T
        """
        ca.Callback.__init__(self)
        self._basis = basis
        idx = np.asarray(index, dtype=int).reshape(-1)  # order 2t + i, as the Hessian
        self._n = len(idx) // 2
        self._weight = 1.0 / self._n if weight is None else weight
        rows, cols = np.meshgrid(idx, idx, indexing="ij")
        keep = rows <= cols
        flat = np.arange(idx.size**2, dtype=float).reshape(idx.size, idx.size)
        # A DM holding each kept entry's flat Hessian index tells the nonzero order.
        order = ca.DM.triplet(
            rows[keep].tolist(), cols[keep].tolist(), ca.DM(flat[keep] + 1.0), n_x, n_x
        )
        self._sparsity = order.sparsity()
        self._gather = np.asarray(order.nonzeros(), dtype=int) - 1
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 3

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        if i < 2:
            return ca.Sparsity.dense(self._n, 1)
        return ca.Sparsity.dense(*self._basis.n_modes)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return self._sparsity

    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg: tuple[memoryview, ...], res: tuple[memoryview, ...]) -> int:
        k_0, k_1 = self._basis.n_modes
        w_0 = np.frombuffer(arg[0], dtype=float)
        w_1 = np.frombuffer(arg[1], dtype=float)
        phi_k = np.frombuffer(arg[2], dtype=float).reshape(k_1, k_0).T  # column-major
        hess = ergodic_metric_hessian(
            self._basis, np.column_stack([w_0, w_1]), phi_k, weight=self._weight
        )
        out = np.frombuffer(res[0], dtype=float)
        out[:] = hess.ravel()[self._gather]
        return 0
