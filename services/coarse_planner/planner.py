"""Coarse ergodic planner for the rover body (BL-ETO paper, Eq. 4 and Sec. IV-B).

Solves, for a horizon of T steps,

    min_{x, u}  E(x_{1:T}, Phi_c) + sum_t u_t^T R u_t                              (Eq. 4)
    s.t.        x_{t+1} = f(x_t, u_t),  x_0 = start,
                g(x_t) in W shrunk by a margin,  0 <= v_t <= v_max,  |omega_t| <= omega_max,

with the discrete unicycle f (state x = (x, y, heading), control u = (v, omega)):

    x_{t+1} = x_t + v_t cos(heading_t)
    y_{t+1} = y_t + v_t sin(heading_t)
    heading_{t+1} = heading_t + omega_t

v_t is the step length [m/step] (the paper's "maximum allowable change in position"), omega_t
the turn per step [rad/step], and E the ergodic metric of `common.ergodic` (Eq. 3).

Transcription: multiple shooting with CasADi SX (`expand=True`), IPOPT with MUMPS and the exact
Hessian. The NLP is built once; each solve only changes the parameters (phi_k, x_0) and the
bounds. Positions are scaled to the unit box inside the NLP (E does not change, see
`common.ergodic`), which makes IPOPT's tolerances meaningful for a metric of size ~1e-2.

Solver settings (measured on seeded maps, see deploy/benchmarks/planners.py): mu_init 1e-3
(the guess is feasible, the default 0.1 wastes iterations), objective scaled by 10 with
tol 1e-5 (ends within 0.1% of the fully converged cost), and for warm re-solves the shifted
primal-dual point with warm_start_init_point, mu_init 1e-5 and small bound pushes.

Notes where this departs from the paper or the obvious implementation:
- E averages the T states the plan reaches, x_{1:T}; the paper writes x_{0:T-1}. x_0 is fixed,
  and with x_{0:T-1} the last control would have no effect on the cost.
- The Hessian of E is evaluated by `ErgodicHessianCallback` (numpy, separable) instead of
  CasADi's automatic second derivatives, which were ~2 ms per evaluation and dominated the
  solve time. It is the exact Hessian, not an approximation.
- Initial guesses come from Mathew & Mezic's spectral multiscale coverage (SMC) feedback law
  run on the unicycle: a feasible, already roughly ergodic trajectory. Different guesses end in
  different local minima; `n_starts > 1` solves from several and keeps the best.
- A start closer to the edge than the margin relaxes the margin to the start's coordinate, so
  that a feasible plan always exists.
- Memory (``memory_steps > 0``; the paper plans each horizon afresh): the last n body positions
  v_j the rover occupied stay in c_k, as in receding-horizon ergodic exploration (Mavrommati et
  al., IEEE T-RO 2018), so a replan goes where the rover has not been. With
  c_k = (S_k + sum_t F_k(x_t)) / (n + T), S_k = sum_j F_k(v_j), E equals (T / (n + T))^2 times
  the memoryless E against phi'_k = ((n + T) phi_k - S_k) / T: the NLP is unchanged and phi'_k
  is its parameter.
- Footprint (``footprint_m > 0``; the paper plans the body as a point): the camera images the
  ground around the rover, not the point it stands on, so what should be ergodic is the
  trajectory's time average blurred by what the camera reaches. E_G = sum_k Lambda_k
  (G_k c_k - phi_k)^2 with G_k the footprint's transform (`common.ergodic.footprint_gain`),
  solved as the plain metric with weights Lambda_k G_k^2 against phi_k / G_k (memory as above
  with that target). The plan's reported ``ergodic_metric`` stays the paper's E; ``cost`` is
  what was minimised.
- A fleet (``others``; issue 32): the other rovers' positions (their driven tracks and current
  plans) enter c_k as memory does, all of them, so E is the metric of the fleet's combined
  time average (Eq. 3 over every rover's points; decentralised ergodic control shares the c_k
  of each agent's trajectory the same way: Abraham & Murphey, RA-L 2018). Each rover then
  plans where the others have not been and will not go.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from common.ergodic import (
    Basis,
    ErgodicHessianCallback,
    ergodic_metric,
    ergodic_metric_casadi,
    map_coefficients,
    trajectory_coefficients,
    validate_map,
    validate_points,
    with_footprint,
)
from common.ipopt import SolveStatus, solve_status
from common.workspace import WORKSPACE

#: Feasibility tolerance for dynamics and bounds in the scaled NLP [unit box]; IPOPT's own
#: constr_viol_tol (1e-4) so that what IPOPT calls solved is feasible here (1 cm at 100 m).
_FEAS_TOL = 1e-4


class CoarsePlannerConfig(BaseModel):
    """Configuration of the coarse (rover body) planner. Every field has a default."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    workspace_m: tuple[float, float] = Field(
        (WORKSPACE.size_m, WORKSPACE.size_m),
        description="workspace side lengths (L_x, L_y) [m]; the map covers [0, L_x] x [0, L_y] "
        "(the service: [common.workspace] size_m, both)",
    )
    map_shape: tuple[int, int] = Field(
        (WORKSPACE.cells, WORKSPACE.cells),
        description="shape of the coarse map Phi_c [cells] (docs/conventions.md; the service: "
        "[common.workspace] cells, both)",
    )
    horizon: int = Field(48, ge=1, description="planning horizon T [steps] (paper: 48)")
    n_modes: int = Field(10, ge=1, description="Fourier modes per axis K [-]")
    max_step_m: float = Field(5.5, gt=0, description="maximum step length v_max [m/step]")
    min_step_m: float = Field(
        3.0,
        ge=0,
        description="minimum step length v_min [m/step]; > 0 makes every coarse step move the "
        "rover (the paper's first draft asked for equal steps), so a camera sweep per step "
        "never re-images the same spot (paper.toml: 0, Eq. 4's largest step only)",
    )
    max_turn_rad: float = Field(1.0, gt=0, description="maximum turn per step [rad/step]")
    footprint_m: float = Field(
        0.0,
        ge=0,
        le=50.0,
        description="radius of the ground the camera images around the body [m]: E is taken "
        "of the trajectory blurred by it (module docstring); 0 plans the body as a point "
        "(the paper)",
    )
    memory_steps: int = Field(
        0,
        ge=0,
        description="past body positions kept in c_k [steps]; 0 plans each horizon afresh "
        "(the paper)",
    )
    control_weight: tuple[float, float] = Field(
        (1e-6, 1e-4),
        description="diagonal of R: (speed [1/(m/step)^2], turn [1/(rad/step)^2])",
    )
    margin_m: float = Field(1.0, ge=0, description="keep-out margin along the workspace edge [m]")
    n_starts: int = Field(
        1, ge=1, le=6, description="initial guesses solved on a cold plan; best kept [-]"
    )
    max_iter: int = Field(100, ge=1, description="IPOPT iteration limit, cold solve [-]")
    warm_max_iter: int = Field(50, ge=1, description="IPOPT iteration limit, warm re-solve [-]")
    tol: float = Field(1e-5, gt=0, description="IPOPT tol on the unit-box-scaled NLP, cold [-]")
    warm_tol: float = Field(
        1e-4, gt=0, description="IPOPT tol, warm re-solve (E within ~0.5% of converged) [-]"
    )
    objective_scale: float = Field(
        10.0,
        gt=0,
        description="IPOPT obj_scaling_factor; E is ~1e-2, and without it tol=1e-4 stopped "
        "~3% above the converged cost [-]",
    )
    mu_init: float = Field(1e-3, gt=0, description="IPOPT initial barrier parameter, cold [-]")
    warm_mu_init: float = Field(
        1e-5, gt=0, description="IPOPT initial barrier parameter, warm re-solve [-]"
    )
    ipopt_options: dict[str, Any] = Field(
        default_factory=dict,
        description="extra IPOPT options (without the 'ipopt.' prefix), override the above",
    )

    @model_validator(mode="after")
    def _check(self) -> CoarsePlannerConfig:
        if min(self.workspace_m) <= 0:
            raise ValueError("workspace_m must be positive")
        if 2 * self.margin_m >= min(self.workspace_m):
            raise ValueError("margin_m must be less than half the workspace")
        if min(self.map_shape) < 1:
            raise ValueError("map_shape must be positive")
        if min(self.control_weight) < 0:
            raise ValueError("control_weight must be non-negative")
        if self.min_step_m > self.max_step_m:
            raise ValueError("min_step_m must not exceed max_step_m")
        return self


@dataclass(frozen=True)
class CoarsePlan:
    """Result of a coarse solve.

    Attributes:
        states: (T + 1, 3) rows (x [m], y [m], heading [rad]); states[0] is the start and
            states[t + 1] = f(states[t], controls[t]). Heading is not wrapped.
        controls: (T, 2) rows (step length [m/step], turn [rad/step])
        ergodic_metric: E of states[1:] against the map (Eq. 3) [-]
        cost: E plus the control cost (Eq. 4; with memory, E against phi'_k) [-]
        status: "solved", "acceptable", "max_iter" or "failed" (IPOPT outcome of the kept
            solve); on "failed" the plan is the best feasible one available (at worst the
            initial guess, which is always feasible)
        feasible: dynamics and bounds hold (to 1e-4 of the workspace size)
        iterations: IPOPT iterations, summed over all solves of this call
        solve_ms: wall time of the call, guesses and all solves included [ms]
        warm_started: the kept solve started from the previous plan
    """

    states: np.ndarray
    controls: np.ndarray
    ergodic_metric: float
    cost: float
    status: SolveStatus
    feasible: bool
    iterations: int
    solve_ms: float
    warm_started: bool


@dataclass(frozen=True)
class _Problem:
    """One solve's data in scaled NLP units (private)."""

    phi_k: np.ndarray  # map coefficients (K, K)
    target_k: np.ndarray  # coefficients the plan's c_k aims at: phi'_k (module docstring)
    start: np.ndarray  # start as given (3,) [m, m, rad]
    x_0: np.ndarray  # scaled start (3,)
    lbx: np.ndarray  # variable bounds
    ubx: np.ndarray
    lower: np.ndarray  # scaled position bounds (2,)
    upper: np.ndarray


@dataclass
class _Solution:
    """One IPOPT outcome in scaled NLP variables (private)."""

    x: np.ndarray  # (3, T + 1) scaled states
    u: np.ndarray  # (2, T) scaled controls
    lam_x: np.ndarray
    lam_g: np.ndarray
    cost: float
    status: SolveStatus
    feasible: bool
    iterations: int
    from_solver: bool = field(default=True)


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi) [rad]."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def unicycle_rollout(start: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """States (T + 1, 3) of the discrete unicycle from `start` under `controls` (T, 2)."""
    states = np.empty((len(controls) + 1, 3))
    states[0] = start
    for t, (v, omega) in enumerate(controls):
        x, y, heading = states[t]
        states[t + 1] = (x + v * np.cos(heading), y + v * np.sin(heading), heading + omega)
    return states


def smc_guess(
    basis: Basis,
    phi_k: np.ndarray,
    start: np.ndarray,
    horizon: int,
    v_max: float,
    omega_max: float,
    lower: np.ndarray,
    upper: np.ndarray,
    first_turn: float | None = None,
    speed_fraction: float = 0.7,
    gain: float = 0.5,
    v_min: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Feasible initial guess from spectral multiscale coverage on the unicycle.

    Mathew & Mezic (2011) steer along -B with B = sum_k Lambda_k S_k grad F_k(x_t) and
    S_k = sum_{s <= t} (F_k(x_s) - phi_k). Here the heading turns towards -B by at most
    omega_max per step (gain times the heading error), the step length is
    max(v_min, speed_fraction * v_max), shortened where it would leave [lower, upper] (then
    the guess may break the v_min bound for a step, which IPOPT repairs).

    Args:
        basis, phi_k: basis and map coefficients, in the same units as `start`
        start: (x, y, heading) [box units, rad]
        lower, upper: position bounds (2,) [box units]
        first_turn: turn of the first step as a fraction of omega_max (None: SMC's choice)

    Returns:
        (states (T + 1, 3), controls (T, 2)), satisfying dynamics and bounds.
    """
    states = np.empty((horizon + 1, 3))
    controls = np.empty((horizon, 2))
    states[0] = start
    s_k = np.zeros_like(phi_k)
    centre = 0.5 * (lower + upper)
    for t in range(horizon):
        x, y, heading = states[t]
        step = np.array([np.cos(heading), np.sin(heading)])
        # Longest step along the heading that stays inside the bounds.
        v = max(v_min, speed_fraction * v_max)
        for i, p in enumerate((x, y)):
            if step[i] > 1e-12:
                v = min(v, (upper[i] - p) / step[i])
            elif step[i] < -1e-12:
                v = min(v, (lower[i] - p) / step[i])
        v = max(v, 0.0)
        nx, ny = x + v * step[0], y + v * step[1]
        cos_0 = np.cos(basis.kappa_0 * (nx - basis.lower[0]))
        cos_1 = np.cos(basis.kappa_1 * (ny - basis.lower[1]))
        s_k += np.outer(cos_0, cos_1) / basis.h_k - phi_k
        omega: float | np.ndarray
        if t == 0 and first_turn is not None:
            omega = first_turn * omega_max
        else:
            sin_0 = -basis.kappa_0 * np.sin(basis.kappa_0 * (nx - basis.lower[0]))
            sin_1 = -basis.kappa_1 * np.sin(basis.kappa_1 * (ny - basis.lower[1]))
            a = basis.lambda_k * s_k / basis.h_k
            b = np.array([sin_0 @ a @ cos_1, cos_0 @ a @ sin_1])
            # Near the edge head back inside; otherwise follow -B (SMC).
            near_edge = v < 0.5 * speed_fraction * v_max
            if near_edge or np.linalg.norm(b) < 1e-12:
                target = np.arctan2(centre[1] - ny, centre[0] - nx)
            else:
                target = np.arctan2(-b[1], -b[0])
            omega = gain * wrap_angle(target - heading)
            if near_edge:
                omega = wrap_angle(target - heading)
        omega = float(np.clip(omega, -omega_max, omega_max))
        controls[t] = (v, omega)
        states[t + 1] = (nx, ny, heading + omega)
    return states, controls


#: Initial-guess variants for multi-start, in order of use: (first turn as a fraction of the
#: turn limit, or None for SMC's own; speed fraction). Ordered by the mean E reached from each
#: (and, for the second, by the best pair) on 30 seeded map/start cases; which local minimum a
#: guess leads to varies from case to case, hence `n_starts`.
_GUESS_VARIANTS: tuple[tuple[float | None, float], ...] = (
    (1.0, 0.7),
    (-1.0, 0.4),
    (None, 0.7),
    (None, 1.0),
    (1.0, 1.0),
    (-1.0, 0.7),
)


class CoarsePlanner:
    """Ergodic trajectory optimiser for the rover body; build once, call `plan`/`replan`.

    Not thread-safe: one planner per thread.
    """

    def __init__(self, config: CoarsePlannerConfig | None = None) -> None:
        self.config = config or CoarsePlannerConfig()
        cfg = self.config
        self._T = cfg.horizon
        # Positions inside the NLP are p * scale, so the workspace fits the unit box.
        self._scale = 1.0 / max(cfg.workspace_m)
        box = (cfg.workspace_m[0] * self._scale, cfg.workspace_m[1] * self._scale)
        self.basis = Basis.for_box(box, cfg.n_modes)
        # the basis the NLP minimises E over: the paper's, or E_G's (module docstring)
        self._objective, self._gain = self.basis, None
        if cfg.footprint_m > 0:
            self._objective, self._gain = with_footprint(self.basis, cfg.footprint_m * self._scale)
        self._last: _Solution | None = None
        self._build()

    # --- NLP construction ------------------------------------------------------------------

    def _build(self) -> None:
        cfg, T = self.config, self._T
        k_0, k_1 = self.basis.n_modes
        x = ca.SX.sym("x", 3, T + 1)  # scaled (x, y), heading [rad]
        u = ca.SX.sym("u", 2, T)  # scaled step length, turn [rad/step]
        phi_k = ca.SX.sym("phi_k", k_0, k_1)
        x_0 = ca.SX.sym("x_0", 3)

        constraints = [x[:, 0] - x_0]
        for t in range(T):
            heading, v = x[2, t], u[0, t]
            x_next = x[:, t] + ca.vertcat(v * ca.cos(heading), v * ca.sin(heading), u[1, t])
            constraints.append(x[:, t + 1] - x_next)  # x_{t+1} = f(x_t, u_t), Eq. 4
        g = ca.vertcat(*constraints)

        energy = ergodic_metric_casadi(self._objective, x[0, 1:].T, x[1, 1:].T, phi_k)  # Eq. 3
        r_v, r_omega = cfg.control_weight
        # u^T R u with R in physical units: the scaled step is v * scale.
        control_cost = ca.sum2(r_v / self._scale**2 * u[0, :] ** 2 + r_omega * u[1, :] ** 2)

        w = ca.vertcat(ca.vec(x), ca.vec(u))
        p = ca.vertcat(ca.vec(phi_k), x_0)
        self._n_w, self._n_g = w.shape[0], g.shape[0]
        self._n_x = 3 * (T + 1)

        # Hessian of the Lagrangian: SX for dynamics and control cost, numpy for E.
        lam_f = ca.SX.sym("lam_f")
        lam_g = ca.SX.sym("lam_g", self._n_g)
        rest = ca.triu(ca.hessian(lam_f * control_cost + ca.dot(lam_g, g), w)[0])
        hess_rest = ca.Function("hess_rest", [w, p, lam_f, lam_g], [rest])
        index = np.column_stack([3 * np.arange(1, T + 1), 3 * np.arange(1, T + 1) + 1])
        self._hess_e = ErgodicHessianCallback("hess_e", self._objective, index, self._n_w)
        w_m = ca.MX.sym("w", self._n_w)
        p_m = ca.MX.sym("p", p.shape[0])
        lam_f_m = ca.MX.sym("lam_f")
        lam_g_m = ca.MX.sym("lam_g", self._n_g)
        x_m = ca.reshape(w_m[: self._n_x], 3, T + 1)
        phi_m = ca.reshape(p_m[: k_0 * k_1], k_0, k_1)
        hess = hess_rest(w_m, p_m, lam_f_m, lam_g_m) + lam_f_m * self._hess_e(
            x_m[0, 1:].T, x_m[1, 1:].T, phi_m
        )
        hess_lag = ca.Function(
            "nlp_hess_l",
            [w_m, p_m, lam_f_m, lam_g_m],
            [hess],
            ["x", "p", "lam_f", "lam_g"],
            ["triu_hess_gamma_x_x"],
        )

        nlp = {"x": w, "p": p, "f": energy + control_cost, "g": g}
        common = {
            "expand": True,
            "print_time": False,
            "hess_lag": hess_lag,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.linear_solver": "mumps",
            "ipopt.hessian_approximation": "exact",
            "ipopt.obj_scaling_factor": cfg.objective_scale,
        }
        cold: dict[str, Any] = {
            **common,
            "ipopt.tol": cfg.tol,
            "ipopt.max_iter": cfg.max_iter,
            "ipopt.mu_init": cfg.mu_init,
        }
        warm: dict[str, Any] = {
            **common,
            "ipopt.tol": cfg.warm_tol,
            "ipopt.max_iter": cfg.warm_max_iter,
            "ipopt.mu_init": cfg.warm_mu_init,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-6,
            "ipopt.warm_start_bound_frac": 1e-6,
            "ipopt.warm_start_slack_bound_push": 1e-6,
            "ipopt.warm_start_slack_bound_frac": 1e-6,
            "ipopt.warm_start_mult_bound_push": 1e-6,
        }
        extra = {f"ipopt.{k}": v for k, v in cfg.ipopt_options.items()}
        self._solver_cold = ca.nlpsol("coarse_cold", "ipopt", nlp, {**cold, **extra})
        self._solver_warm = ca.nlpsol("coarse_warm", "ipopt", nlp, {**warm, **extra})

    # --- public API --------------------------------------------------------------------------

    def plan(
        self,
        phi_c: np.ndarray,
        start: np.ndarray | tuple[float, float, float],
        visited: np.ndarray | None = None,
        others: np.ndarray | None = None,
    ) -> CoarsePlan:
        """Cold plan from `start` on the map `phi_c`; replaces any previous plan.

        Solves from `config.n_starts` SMC initial guesses and keeps the best feasible result.

        Args:
            phi_c: coarse map, shape `config.map_shape`, non-negative, any scale
            start: (x [m], y [m], heading [rad]) inside the workspace
            visited: (n, 2) past body positions [m], oldest first; the last
                `config.memory_steps` of them stay in c_k (none when memory_steps is 0)
            others: (m, 2) positions of the other rovers of a fleet [m] (their driven tracks
                and their current plans): all of them stay in c_k, so E is the fleet's
                (module docstring)

        Raises:
            ValueError: the map is invalid (see `validate_map`) or the start is outside the
                workspace or not finite.
        """
        t_begin = time.perf_counter()
        problem = self._setup(phi_c, start, visited, others)
        best: _Solution | None = None
        iterations = 0
        for first_turn, fraction in _GUESS_VARIANTS[: self.config.n_starts]:
            guess = self._guess(problem, first_turn, fraction)
            sol = self._solve(self._solver_cold, problem, guess)
            iterations += sol.iterations
            if best is None or _better(sol, best):
                best = sol
        assert best is not None
        return self._finish(best, problem, iterations, t_begin, warm=False)

    def replan(
        self,
        phi_c: np.ndarray,
        start: np.ndarray | tuple[float, float, float],
        steps_executed: int = 1,
        visited: np.ndarray | None = None,
        others: np.ndarray | None = None,
    ) -> CoarsePlan:
        """Re-solve warm-started from the previous plan shifted by `steps_executed`.

        The guess is the previous plan's states, controls and multipliers shifted by
        `steps_executed` (the tail repeats the last control) with x_0 replaced by the actual
        start. Falls back to a cold `plan` when there is no usable previous plan, when the
        shift leaves nothing of it (steps_executed < 0 or >= T), or when the warm solve does
        not end feasible.

        Args:
            phi_c: the (possibly updated) coarse map
            start: the rover's actual state (x [m], y [m], heading [rad])
            steps_executed: steps of the previous plan executed since it was made [-]
            visited: past body positions, as for `plan`
            others: the other rovers' positions, as for `plan`
        """
        if self._last is None or not 0 <= steps_executed < self._T:
            return self.plan(phi_c, start, visited, others)
        t_begin = time.perf_counter()
        problem = self._setup(phi_c, start, visited, others)
        guess = self._shifted(self._last, problem, steps_executed)
        sol = self._solve(self._solver_warm, problem, guess)
        if sol.status == "failed" or not sol.feasible:
            cold = self.plan(phi_c, start, visited, others)
            ms = (time.perf_counter() - t_begin) * 1e3
            return replace(cold, iterations=cold.iterations + sol.iterations, solve_ms=ms)
        return self._finish(sol, problem, sol.iterations, t_begin, warm=True)

    def initial_guess(
        self, phi_c: np.ndarray, start: np.ndarray | tuple[float, float, float], variant: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """The cold solve's initial guess number `variant` (0 .. 5), in physical units.

        Returns:
            (states (T + 1, 3) [m, m, rad], controls (T, 2) [m/step, rad/step]); feasible.
        """
        problem = self._setup(phi_c, start)
        first_turn, fraction = _GUESS_VARIANTS[variant]
        guess = self._guess(problem, first_turn, fraction)
        states, controls = guess.x.T.copy(), guess.u.T.copy()
        states[:, :2] /= self._scale
        controls[:, 0] /= self._scale
        return states, controls

    def reset(self) -> None:
        """Forget the previous plan (the next `replan` is cold)."""
        self._last = None

    def warm_start(self) -> dict[str, Any] | None:
        """What the next `replan` warm-starts from (the last feasible solve), as plain data
        for a checkpoint: a planner restarted with it plans as this one would."""
        s = self._last
        if s is None:
            return None
        arrays = {k: getattr(s, k) for k in ("x", "u", "lam_x", "lam_g")}
        out: dict[str, Any] = {
            k: {"shape": list(a.shape), "data": np.ascontiguousarray(a, np.float64).tobytes()}
            for k, a in arrays.items()
        }
        out.update(cost=s.cost, status=s.status, feasible=s.feasible, iterations=s.iterations)
        return out

    def restore_warm_start(self, state: dict[str, Any] | None) -> None:
        """Take a `warm_start` of a planner of the same configuration (None: cold)."""
        if state is None:
            self._last = None
            return
        arrays: dict[str, Any] = {
            k: np.frombuffer(state[k]["data"], np.float64).reshape(state[k]["shape"]).copy()
            for k in ("x", "u", "lam_x", "lam_g")
        }
        self._last = _Solution(
            **arrays,
            cost=float(state["cost"]),
            status=state["status"],
            feasible=bool(state["feasible"]),
            iterations=int(state["iterations"]),
        )

    # --- internals ---------------------------------------------------------------------------

    def _setup(
        self,
        phi_c: np.ndarray,
        start: np.ndarray | tuple[float, float, float],
        visited: np.ndarray | None = None,
        others: np.ndarray | None = None,
    ) -> _Problem:
        """Validate the inputs and scale them into the NLP's units."""
        cfg, T = self.config, self._T
        p = validate_map(phi_c, cfg.map_shape)
        memory = validate_points(visited)
        memory = memory[len(memory) - min(len(memory), cfg.memory_steps) :] * self._scale
        if others is not None:  # the fleet's other tracks and plans, all of them
            memory = np.vstack([memory, validate_points(others, "others") * self._scale])
        start_a = np.asarray(start, dtype=float)
        if start_a.shape != (3,) or not np.all(np.isfinite(start_a)):
            raise ValueError(f"start must be three finite numbers (x, y, heading), got {start}")
        size = np.asarray(cfg.workspace_m)
        if np.any(start_a[:2] < 0) or np.any(start_a[:2] > size):
            raise ValueError(
                f"start ({start_a[0]:g}, {start_a[1]:g}) m is outside the workspace "
                f"[0, {size[0]:g}] x [0, {size[1]:g}] m"
            )
        # Workspace minus margin, relaxed to contain the start (module docstring).
        lower = np.minimum(cfg.margin_m, start_a[:2]) * self._scale
        upper = np.maximum(size - cfg.margin_m, start_a[:2]) * self._scale
        x_lo = np.tile([lower[0], lower[1], -np.inf], T + 1)
        x_hi = np.tile([upper[0], upper[1], np.inf], T + 1)
        x_lo[:3], x_hi[:3] = -np.inf, np.inf  # x_0 is fixed by its equality constraint
        u_lo = np.tile([cfg.min_step_m * self._scale, -cfg.max_turn_rad], T)
        u_hi = np.tile([cfg.max_step_m * self._scale, cfg.max_turn_rad], T)
        phi_k = map_coefficients(self.basis, p)
        target_k = phi_k if self._gain is None else phi_k / self._gain
        if len(memory):  # phi'_k = ((n + T) phi_k - S_k) / T, module docstring
            s_k = trajectory_coefficients(self.basis, memory, weight=1.0)
            target_k = ((len(memory) + T) * target_k - s_k) / T
        return _Problem(
            phi_k=phi_k,
            target_k=target_k,
            start=start_a,
            x_0=np.array([start_a[0] * self._scale, start_a[1] * self._scale, start_a[2]]),
            lbx=np.concatenate([x_lo, u_lo]),
            ubx=np.concatenate([x_hi, u_hi]),
            lower=lower,
            upper=upper,
        )

    def _guess(self, problem: _Problem, first_turn: float | None, fraction: float) -> _Solution:
        states, controls = smc_guess(
            self._objective,
            problem.target_k,
            problem.x_0,
            self._T,
            self.config.max_step_m * self._scale,
            self.config.max_turn_rad,
            problem.lower,
            problem.upper,
            first_turn=first_turn,
            speed_fraction=fraction,
            v_min=self.config.min_step_m * self._scale,
        )
        return _Solution(
            x=states.T,
            u=controls.T,
            lam_x=np.zeros(self._n_w),
            lam_g=np.zeros(self._n_g),
            cost=np.inf,
            status="failed",
            feasible=True,
            iterations=0,
            from_solver=False,
        )

    def _shifted(self, last: _Solution, problem: _Problem, s: int) -> _Solution:
        """Previous solution shifted by s steps; the tail repeats the last control."""
        T = self._T
        u = np.concatenate([last.u[:, s:], np.repeat(last.u[:, -1:], s, axis=1)], axis=1)
        x = np.empty_like(last.x)
        x[:, : T + 1 - s] = last.x[:, s:]
        for t in range(T - s, T):
            heading, v = x[2, t], u[0, t]
            x[:, t + 1] = x[:, t] + (v * np.cos(heading), v * np.sin(heading), u[1, t])
        x[:, 0] = problem.x_0
        w = np.clip(np.concatenate([x.T.ravel(), u.T.ravel()]), problem.lbx, problem.ubx)
        lam_x = _shift_blocks(last.lam_x[: self._n_x], 3, s)
        lam_u = _shift_blocks(last.lam_x[self._n_x :], 2, s)
        lam_g = _shift_blocks(last.lam_g, 3, s, pad_zero=True)
        return _Solution(
            x=w[: self._n_x].reshape(T + 1, 3).T,
            u=w[self._n_x :].reshape(T, 2).T,
            lam_x=np.concatenate([lam_x, lam_u]),
            lam_g=lam_g,
            cost=np.inf,
            status="failed",
            feasible=False,
            iterations=0,
            from_solver=False,
        )

    def _solve(self, solver: ca.Function, problem: _Problem, guess: _Solution) -> _Solution:
        """One IPOPT solve; an infeasible outcome falls back to a feasible guess."""
        res = solver(
            x0=np.concatenate([guess.x.T.ravel(), guess.u.T.ravel()]),
            p=np.concatenate([problem.target_k.ravel(order="F"), problem.x_0]),
            lbx=problem.lbx,
            ubx=problem.ubx,
            lbg=0.0,
            ubg=0.0,
            lam_x0=guess.lam_x,
            lam_g0=guess.lam_g,
        )
        stats = solver.stats()
        status = solve_status(stats)
        w = np.asarray(res["x"]).ravel()
        x = w[: self._n_x].reshape(self._T + 1, 3).T
        u = w[self._n_x :].reshape(self._T, 2).T
        iterations = int(stats.get("iter_count", 0))
        if not self._is_feasible(x, u, problem) and guess.feasible:
            # Report the solver's outcome, but keep the (feasible) guess as the plan.
            return replace(
                guess,
                cost=self._cost(guess.x, guess.u, problem.target_k),
                status="max_iter" if status == "max_iter" else "failed",
                iterations=iterations,
            )
        return _Solution(
            x=x,
            u=u,
            lam_x=np.asarray(res["lam_x"]).ravel(),
            lam_g=np.asarray(res["lam_g"]).ravel(),
            cost=float(res["f"]),
            status=status,
            feasible=self._is_feasible(x, u, problem),
            iterations=iterations,
        )

    def _is_feasible(self, x: np.ndarray, u: np.ndarray, problem: _Problem) -> bool:
        """Dynamics, start and bounds hold to `_FEAS_TOL` (scaled units)."""
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
            return False
        w = np.concatenate([x.T.ravel(), u.T.ravel()])
        if np.any(w < problem.lbx - _FEAS_TOL) or np.any(w > problem.ubx + _FEAS_TOL):
            return False
        heading = x[2, :-1]
        step = np.vstack([u[0] * np.cos(heading), u[0] * np.sin(heading), u[1]])
        defect = np.abs(x[:, 1:] - x[:, :-1] - step).max()
        return bool(defect <= _FEAS_TOL and np.abs(x[:, 0] - problem.x_0).max() <= _FEAS_TOL)

    def _cost(self, x: np.ndarray, u: np.ndarray, phi_k: np.ndarray) -> float:
        """Eq. 4 objective of a scaled solution."""
        r_v, r_omega = self.config.control_weight
        energy = ergodic_metric(self._objective, x[:2, 1:].T, phi_k)
        return energy + float(np.sum(r_v * (u[0] / self._scale) ** 2 + r_omega * u[1] ** 2))

    def _finish(
        self, sol: _Solution, problem: _Problem, iterations: int, t_begin: float, warm: bool
    ) -> CoarsePlan:
        # Only a feasible solver outcome is a good warm start for the next replan.
        self._last = sol if (sol.from_solver and sol.feasible) else None
        states = sol.x.T.copy()
        states[:, :2] /= self._scale
        states[0] = problem.start  # exactly, not the solver's copy
        controls = sol.u.T.copy()
        controls[:, 0] /= self._scale
        return CoarsePlan(
            states=states,
            controls=controls,
            ergodic_metric=ergodic_metric(self.basis, sol.x[:2, 1:].T, problem.phi_k),
            cost=self._cost(sol.x, sol.u, problem.target_k),
            status=sol.status,
            feasible=sol.feasible,
            iterations=iterations,
            solve_ms=(time.perf_counter() - t_begin) * 1e3,
            warm_started=warm,
        )


def _better(a: _Solution, b: _Solution) -> bool:
    """a is preferable to b: feasible first, then lower cost."""
    if a.feasible != b.feasible:
        return a.feasible
    return a.cost < b.cost


def _shift_blocks(v: np.ndarray, size: int, s: int, pad_zero: bool = False) -> np.ndarray:
    """Shift a vector of consecutive `size`-blocks left by s blocks; pad with the last one."""
    blocks = v.reshape(-1, size)
    pad = np.zeros((s, size)) if pad_zero else np.repeat(blocks[-1:], s, axis=0)
    return np.concatenate([blocks[s:], pad]).ravel()
