"""Fine ergodic planner for the mast camera (BL-ETO paper, Eq. 4 and Sec. IV-C).

The camera's exploration space is the angle box yaw x pitch = [-135, 135] x [-90, 90] deg of
the fine map Phi_f (docs/conventions.md). A sweep takes T images (paper: T = 5); the planner
chooses where, solving

    min_{y, u}  E(y_{1:T}, Phi_f) + sum_t u_t^T R u_t                               (Eq. 4)
    s.t.        y_t = y_{t-1} + u_t  (single integrator),  y_0 = start,
                |u_t,i| <= max slew per axis,  yaw in (-135, 135) deg,  pitch in bounds,

with y_t = (yaw_t, pitch_t) [rad] the pose of image t and E the ergodic metric of
`common.ergodic` (Eq. 3) on the angle box. The problem is tiny (2T variables, 2T linear
constraints), built with CasADi SX and solved by IPOPT with the exact Hessian; one NLP per
number of remaining steps, built on first use and cached.

Replanning mid-sweep (paper Sec. IV-C: after a detection, re-plan the remaining T - s steps):
the images already taken keep their place in c_k. With n_v visited poses v_j and m = T - s new
ones, c_k = (sum_j F_k(v_j) + sum_t F_k(y_t)) / (n_v + m), i.e. the sweep's time average; the
visited part enters the NLP as a parameter (`c_offset`).

Notes:
- The start pose is not an image; E averages the T image poses y_{1:T} (the paper's Algorithm 1
  images at every pose of the plan; the start is where the camera already is).
- Yaw is bounded by `yaw_margin_deg` inside +/-135 deg, so it stays strictly inside the
  occlusion-free range. A start outside the pitch bounds relaxes them to contain it.
- Initial guess: a beam search over a grid of reachable poses (each step keeps the sequences
  with the lowest E so far); IPOPT then refines the best. This guards against the many poor
  local minima of a 5-point ergodic metric.

Footprints (beyond the paper; bl-eto+, docs/design.md). Eq. 3 treats each image as the point
of its pose, but an image shows the whole (w_yaw x w_pitch) patch of directions around it (45 x
45 deg here), so five poses a few degrees apart score as well spread while their images
overlap. With ``footprint`` = (w_yaw, w_pitch), each pose's delta is replaced by that patch,
modelled as a Gaussian of the box's variance (sigma = w / sqrt(12) per axis; positive in every
mode, where the box's own sinc changes sign): its cosine coefficients are F_k times

    kappa_k = exp(-(k_0^2 sigma_0^2 + k_1^2 sigma_1^2) / 2)   (k_i the wave numbers),

so c_k becomes the coefficients of the time-averaged footprint, E = sum_k Lambda_k (kappa_k c_k -
phi_k)^2, and the optimum spreads the images' footprints over Phi_f instead of their centres.
It enters as a trajectory basis with h_k / kappa_k (phi_k keeps the plain basis).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from common.ergodic import (
    Basis,
    ergodic_metric,
    ergodic_metric_casadi,
    map_coefficients,
    trajectory_coefficients,
    validate_map,
    validate_points,
)
from common.ipopt import SolveStatus, solve_status
from common.mast import FINE_SHAPE, PITCH_MAX_DEG, PITCH_MIN_DEG, YAW_MAX_DEG, YAW_MIN_DEG

#: Feasibility tolerance for bounds and slew limits [rad].
_FEAS_TOL = 1e-6


class FinePlannerConfig(BaseModel):
    """Configuration of the fine (mast camera) planner. Every field has a default."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    horizon: int = Field(5, ge=1, description="images per sweep T [steps] (paper: 5)")
    n_modes: int = Field(10, ge=1, description="Fourier modes per axis K [-]")
    map_shape: tuple[int, int] = Field(
        FINE_SHAPE, description="shape of the angle-space map Phi_f [cells] (1 deg cells)"
    )
    yaw_range_deg: tuple[float, float] = Field(
        (YAW_MIN_DEG, YAW_MAX_DEG), description="yaw extent of Phi_f, occlusion-free range [deg]"
    )
    pitch_range_deg: tuple[float, float] = Field(
        (PITCH_MIN_DEG, PITCH_MAX_DEG), description="pitch extent of Phi_f [deg]"
    )
    yaw_margin_deg: float = Field(
        1.0, gt=0, description="yaw stays this far inside yaw_range_deg (strict bound) [deg]"
    )
    pitch_bounds_deg: tuple[float, float] = Field(
        (-80.0, 20.0), description="mechanical pitch limits of the mast [deg]"
    )
    max_slew_deg: float = Field(40.0, gt=0, description="maximum slew per step and axis [deg]")
    control_weight: float = Field(1e-3, ge=0, description="R on the slew [1/rad^2]")
    n_starts: int = Field(
        1, ge=1, le=8, description="initial guesses solved (best beams first); best kept [-]"
    )
    guess_grid: int = Field(
        5, ge=2, description="guess search: reachable poses per axis and step [-]"
    )
    guess_beam: int = Field(16, ge=1, description="guess search: beam width [sequences]")
    max_iter: int = Field(100, ge=1, description="IPOPT iteration limit [-]")
    tol: float = Field(1e-4, gt=0, description="IPOPT tol [-]")
    mu_init: float = Field(
        1e-3, gt=0, description="IPOPT initial barrier parameter (the guess is good) [-]"
    )
    ipopt_options: dict[str, Any] = Field(
        default_factory=dict,
        description="extra IPOPT options (without the 'ipopt.' prefix), override the above",
    )

    @model_validator(mode="after")
    def _check(self) -> FinePlannerConfig:
        y_lo, y_hi = self.yaw_range_deg
        p_lo, p_hi = self.pitch_range_deg
        if y_hi - y_lo <= 2 * self.yaw_margin_deg:
            raise ValueError("yaw_range_deg must be wider than twice yaw_margin_deg")
        if p_hi <= p_lo:
            raise ValueError("pitch_range_deg must be increasing")
        b_lo, b_hi = self.pitch_bounds_deg
        if not p_lo <= b_lo < b_hi <= p_hi:
            raise ValueError("pitch_bounds_deg must be increasing and inside pitch_range_deg")
        return self


@dataclass(frozen=True)
class FinePlan:
    """Result of a fine solve.

    Attributes:
        states: (m, 2) image poses (yaw, pitch) [rad], m = steps planned; states[0] is one
            slew from `start`
        controls: (m, 2) slews (d yaw, d pitch) [rad/step]; states = start + cumsum(controls)
        start: (2,) pose the plan starts from [rad]
        visited: (n_v, 2) poses of this sweep's earlier images, held fixed in c_k [rad]
        ergodic_metric: E of visited + states against the map (Eq. 3) [-]
        cost: E plus the control cost (Eq. 4) [-]
        status: "solved", "acceptable", "max_iter" or "failed"; on "failed" the plan is the
            (always feasible) initial guess
        feasible: bounds and slew limits hold (to 1e-6 rad)
        iterations: IPOPT iterations, summed over the starts
        solve_ms: wall time of the call [ms]
    """

    states: np.ndarray
    controls: np.ndarray
    start: np.ndarray
    visited: np.ndarray
    ergodic_metric: float
    cost: float
    status: SolveStatus
    feasible: bool
    iterations: int
    solve_ms: float


class FinePlanner:
    """Ergodic planner for the camera's yaw and pitch over one sweep. Not thread-safe."""

    def __init__(self, config: FinePlannerConfig | None = None) -> None:
        self.config = config or FinePlannerConfig()
        cfg = self.config
        lower = np.radians([cfg.yaw_range_deg[0], cfg.pitch_range_deg[0]])
        upper = np.radians([cfg.yaw_range_deg[1], cfg.pitch_range_deg[1]])
        self.basis = Basis.for_box(tuple(upper - lower), cfg.n_modes, lower=tuple(lower))
        margin = np.radians(cfg.yaw_margin_deg)
        self._yaw_bounds = (lower[0] + margin, upper[0] - margin)
        self._pitch_bounds = tuple(np.radians(cfg.pitch_bounds_deg))
        self._slew = np.radians(cfg.max_slew_deg)
        # per number of new poses and footprint [deg] (None: poses as points, Eq. 3)
        self._solvers: dict[tuple[int, tuple[float, float] | None], ca.Function] = {}

    def trajectory_basis(self, footprint: tuple[float, float] | None) -> Basis:
        """The basis c_k is taken in: the map's for point poses, scaled by the footprint's
        kernel kappa_k (module docstring) for images of ``footprint`` = (w_yaw, w_pitch) [deg]."""
        if footprint is None:
            return self.basis
        sigma = np.radians(np.asarray(footprint, dtype=float)) / np.sqrt(12.0)
        b = self.basis
        kernel = np.exp(
            -0.5 * ((b.kappa_0[:, None] * sigma[0]) ** 2 + (b.kappa_1[None, :] * sigma[1]) ** 2)
        )
        return replace(b, h_k=b.h_k / kernel)

    # --- public API --------------------------------------------------------------------------

    def plan(
        self,
        start_yaw: float,
        start_pitch: float,
        phi_f: np.ndarray,
        steps: int | None = None,
        visited: np.ndarray | None = None,
        footprint: tuple[float, float] | None = None,
        max_slew_deg: float | None = None,
    ) -> FinePlan:
        """Plan `steps` image poses from the camera pose (start_yaw, start_pitch).

        Args:
            start_yaw, start_pitch: current camera pose [rad]
            phi_f: angle-space map, shape `config.map_shape`, non-negative, any scale
            steps: images to plan, default the horizon T
            visited: (n_v, 2) poses [rad] of images already taken in this sweep, kept fixed
                in c_k (see module docstring); default none
            footprint: the images' extent (w_yaw, w_pitch) [deg]: the metric of their
                footprints (module docstring); default None, the poses as points (Eq. 3)
            max_slew_deg: largest slew per step and axis for this plan [deg]; default the
                configured ``max_slew_deg``

        Raises:
            ValueError: invalid map, start outside the yaw/pitch range, or steps < 1.
        """
        t_begin = time.perf_counter()
        steps = self.config.horizon if steps is None else int(steps)
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        p = validate_map(phi_f, self.config.map_shape)
        start = self._check_start(start_yaw, start_pitch)
        visited_a = validate_points(visited)
        if footprint is not None:
            footprint = (float(footprint[0]), float(footprint[1]))
            if not all(0.0 < w <= 360.0 for w in footprint):
                raise ValueError(f"footprint must be positive angles [deg], got {footprint}")
        slew = self._slew if max_slew_deg is None else math.radians(float(max_slew_deg))
        if not (math.isfinite(slew) and slew > 0.0):
            raise ValueError(f"max_slew_deg must be positive, got {max_slew_deg}")
        traj = self.trajectory_basis(footprint)
        phi_k = map_coefficients(self.basis, p)
        weight = 1.0 / (len(visited_a) + steps)
        c_offset = (
            trajectory_coefficients(traj, visited_a, weight=weight)
            if len(visited_a)
            else np.zeros_like(phi_k)
        )
        lower, upper = self._bounds(start)
        solver = self._solver(steps, footprint)
        params = np.concatenate(
            [phi_k.ravel(order="F"), c_offset.ravel(order="F"), start, [weight]]
        )
        lbx = np.tile(lower, steps)
        ubx = np.tile(upper, steps)

        best = None
        iterations = 0
        for guess in self._guesses(
            traj, start, phi_k, c_offset, weight, steps, lower, upper, slew
        ):
            res = solver(x0=guess.ravel(), p=params, lbx=lbx, ubx=ubx, lbg=-slew, ubg=slew)
            stats = solver.stats()
            iterations += int(stats.get("iter_count", 0))
            status = solve_status(stats)
            states = np.asarray(res["x"]).reshape(steps, 2)
            if not self._is_feasible(states, start, lower, upper, slew):
                states, status = guess, "max_iter" if status == "max_iter" else "failed"
            cost = self._cost(traj, states, start, phi_k, c_offset, weight)
            if best is None or cost < best[0]:
                best = (cost, states, status)
        assert best is not None
        cost, states, status = best
        controls = np.diff(np.vstack([start, states]), axis=0)
        return FinePlan(
            states=states,
            controls=controls,
            start=start,
            visited=visited_a.copy(),
            ergodic_metric=ergodic_metric(traj, states, phi_k, weight=weight, c_offset=c_offset),
            cost=cost,
            status=status,
            feasible=self._is_feasible(states, start, lower, upper, slew),
            iterations=iterations,
            solve_ms=(time.perf_counter() - t_begin) * 1e3,
        )

    def replan(
        self,
        previous: FinePlan,
        step: int,
        phi_f: np.ndarray,
        start: tuple[float, float] | None = None,
        footprint: tuple[float, float] | None = None,
        max_slew_deg: float | None = None,
    ) -> FinePlan:
        """Re-plan the rest of a sweep after `step` of `previous`'s images were taken.

        The images taken (previous.visited and previous.states[:step]) stay in c_k; the new
        plan has len(previous.states) - step poses.

        Args:
            previous: the plan being executed
            step: images of `previous` already taken, 1 <= step < len(previous.states)
            phi_f: the updated map
            start: actual camera pose [rad], default previous.states[step - 1]
        """
        m = len(previous.states)
        if not 1 <= step < m:
            raise ValueError(f"step must be in [1, {m - 1}], got {step}")
        visited = np.vstack([previous.visited, previous.states[:step]])
        yaw, pitch = previous.states[step - 1] if start is None else start
        return self.plan(
            float(yaw),
            float(pitch),
            phi_f,
            steps=m - step,
            visited=visited,
            footprint=footprint,
            max_slew_deg=max_slew_deg,
        )

    # --- internals ---------------------------------------------------------------------------

    def _check_start(self, yaw: float, pitch: float) -> np.ndarray:
        start = np.array([yaw, pitch], dtype=float)
        lo = self.basis.lower
        hi = self.basis.lower + self.basis.lengths
        if not np.all(np.isfinite(start)):
            raise ValueError(f"start pose must be finite, got {start}")
        if not (lo[0] < start[0] < hi[0] and lo[1] <= start[1] <= hi[1]):
            raise ValueError(
                f"start (yaw {np.degrees(start[0]):g}, pitch {np.degrees(start[1]):g}) deg is "
                f"outside yaw ({np.degrees(lo[0]):g}, {np.degrees(hi[0]):g}) x pitch "
                f"[{np.degrees(lo[1]):g}, {np.degrees(hi[1]):g}] deg"
            )
        return start

    def _bounds(self, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pose bounds [rad]; relaxed to contain the start (module docstring)."""
        lower = np.array([self._yaw_bounds[0], self._pitch_bounds[0]])
        upper = np.array([self._yaw_bounds[1], self._pitch_bounds[1]])
        return np.minimum(lower, start), np.maximum(upper, start)

    def _solver(self, steps: int, footprint: tuple[float, float] | None = None) -> ca.Function:
        """The NLP solver for `steps` new poses (of images of ``footprint``), built on first
        use."""
        key = (steps, footprint)
        if key in self._solvers:
            return self._solvers[key]
        cfg = self.config
        traj = self.trajectory_basis(footprint)
        k_0, k_1 = self.basis.n_modes
        y = ca.SX.sym("y", 2, steps)  # image poses (yaw, pitch) [rad]
        phi_k = ca.SX.sym("phi_k", k_0, k_1)
        c_offset = ca.SX.sym("c_offset", k_0, k_1)
        start = ca.SX.sym("start", 2)
        weight = ca.SX.sym("weight")
        # Single integrator: u_t = y_t - y_{t-1}, with y_0 = start.
        u = y - ca.horzcat(start, y[:, :-1])
        energy = ergodic_metric_casadi(
            traj, y[0, :].T, y[1, :].T, phi_k, weight=weight, c_offset=c_offset
        )  # Eq. 3 with the sweep's visited poses in c_offset
        cost = energy + cfg.control_weight * ca.sumsqr(u)  # Eq. 4
        nlp = {
            "x": ca.vec(y),
            "p": ca.vertcat(ca.vec(phi_k), ca.vec(c_offset), start, weight),
            "f": cost,
            "g": ca.vec(u),  # slew limits as linear constraints
        }
        opts = {
            "expand": True,
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.linear_solver": "mumps",
            "ipopt.hessian_approximation": "exact",
            "ipopt.max_iter": cfg.max_iter,
            "ipopt.tol": cfg.tol,
            "ipopt.mu_init": cfg.mu_init,
            **{f"ipopt.{k}": v for k, v in cfg.ipopt_options.items()},
        }
        name = f"fine_{steps}" if footprint is None else f"fine_{steps}_footprint"
        self._solvers[key] = ca.nlpsol(name, "ipopt", nlp, opts)
        return self._solvers[key]

    def _guesses(
        self,
        b: Basis,
        start: np.ndarray,
        phi_k: np.ndarray,
        c_offset: np.ndarray,
        weight: float,
        steps: int,
        lower: np.ndarray,
        upper: np.ndarray,
        slew: float,
    ) -> list[np.ndarray]:
        """Feasible initial guesses: the best `n_starts` sequences of a beam search.

        Each step expands every kept sequence by a `guess_grid` x `guess_grid` grid of
        poses reachable in one slew (those outside the bounds dropped) and keeps the
        `guess_beam` sequences with the lowest E of the images so far (visited included).
        """
        cfg = self.config
        offsets_1d = np.linspace(-slew, slew, cfg.guess_grid)
        offsets = np.stack(np.meshgrid(offsets_1d, offsets_1d, indexing="ij"), -1).reshape(-1, 2)
        lam_h2 = b.lambda_k / b.h_k**2
        paths = start[None, None, :]  # (beam, t, 2)
        c_k = np.asarray(c_offset, dtype=float)[None]  # (beam, K_0, K_1)
        for _ in range(steps):
            cand = paths[:, -1, None, :] + offsets[None]  # (B, n, 2)
            inside = np.all((cand >= lower) & (cand <= upper), axis=2)  # offset 0 always is
            cos_0 = np.cos((cand[..., 0, None] - b.lower[0]) * b.kappa_0)  # (B, n, K_0)
            cos_1 = np.cos((cand[..., 1, None] - b.lower[1]) * b.kappa_1)  # (B, n, K_1)
            # E(c + w f) = E(c) + 2 w sum Lambda (c - phi) f + w^2 sum Lambda f^2, with
            # f = F_k(candidate), each sum separable: no (B, n, K_0, K_1) tensor needed.
            a = b.lambda_k * (c_k - phi_k) / b.h_k  # (B, K_0, K_1)
            e_0 = np.sum(b.lambda_k * (c_k - phi_k) ** 2, axis=(1, 2))  # (B,)
            lin = np.sum(np.matmul(cos_0, a) * cos_1, axis=2)  # (B, n)
            quad = np.sum(np.matmul(cos_0**2, lam_h2) * cos_1**2, axis=2)
            energy = np.where(inside, e_0[:, None] + 2.0 * weight * lin + weight**2 * quad, np.inf)
            keep = np.argsort(energy.ravel(), kind="stable")[: min(cfg.guess_beam, inside.sum())]
            beam, cand_i = np.divmod(keep, len(offsets))
            paths = np.concatenate([paths[beam], cand[beam, cand_i][:, None, :]], axis=1)
            f_k = cos_0[beam, cand_i][:, :, None] * cos_1[beam, cand_i][:, None, :] / b.h_k
            c_k = c_k[beam] + weight * f_k
        return [paths[i, 1:] for i in range(min(cfg.n_starts, len(paths)))]

    def _is_feasible(
        self,
        states: np.ndarray,
        start: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        slew: float,
    ) -> bool:
        if not np.all(np.isfinite(states)):
            return False
        slews = np.diff(np.vstack([start, states]), axis=0)
        return bool(
            np.all(states >= lower - _FEAS_TOL)
            and np.all(states <= upper + _FEAS_TOL)
            and np.all(np.abs(slews) <= slew + _FEAS_TOL)
        )

    def _cost(
        self,
        basis: Basis,
        states: np.ndarray,
        start: np.ndarray,
        phi_k: np.ndarray,
        c_offset: np.ndarray,
        weight: float,
    ) -> float:
        slews = np.diff(np.vstack([start, states]), axis=0)
        energy = ergodic_metric(basis, states, phi_k, weight=weight, c_offset=c_offset)
        return energy + self.config.control_weight * float(np.sum(slews**2))
