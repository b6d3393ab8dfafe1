"""Benchmark of the two ergodic planners (no bus), with a plain `casadi.Opti` baseline.

``run()`` plans on seeded maps like the paper's: Phi_c is the uniform prior with two regions
scaled by 50 (Sec. IV-B), alone and with a few detection spikes; Phi_f is the paper's pitch
bands (x500 for -30 < pitch < 0, x2000 for -50 < pitch < -30, Sec. IV-C), alone and with
detection spikes. Figures (wall clock, planners already built):

- ``coarse_cold_ms_p50`` / ``_p90``: `CoarsePlanner.plan` (default config, the default
  mission's: min_step_m = 3 m since issue 31, 0 in records made before; 1 start);
- ``coarse_warm_ms_p50`` / ``_p90``: `CoarsePlanner.replan` after advancing one step;
- ``coarse_warm_map_update_ms_p50``: the same after a detection spike was added to the map;
- ``coarse_ergodic_metric``: mean E of the cold plans on the baseline cases;
- ``coarse_2starts_*``: the same with ``n_starts=2``;
- ``baseline_opti_ms`` / ``baseline_opti_ergodic_metric`` / ``baseline_opti_iterations``: a
  straightforward `casadi.Opti` transcription of the SAME problem (metres, scalar cosine
  products per mode, summed over time, IPOPT defaults, only the output silenced), started
  from the same initial guess as our first start; ``baseline_opti_default_guess_*``: the same
  from Opti's default (all-zero) initial guess. The ms include Opti building its solver, as a
  plain user would pay it on every solve;
- ``fine_ms_p50`` / ``_p90``: `FinePlanner.plan` of a 5-image sweep, and
  ``fine_replan_ms_p50`` for the remaining 3 images after 2;
- ``baseline_fine_opti_ms``: a plain `casadi.Opti` transcription of the SAME camera problem
  (Eq. 4: single integrator, the same pose bounds and slew limits, scalar cosine products per
  mode, IPOPT defaults), from the same initial guess as ours (`fine_opti_baseline`), build
  included.

In the common shape (`report`): ratios project / Opti (issue 18: coarse cold <= 1/40, warm <=
1/100, fine <= 0.1; the ergodic metric of ours / Opti's <= 1, both recomputed from the states
with `common.ergodic.ergodic_metric`). ``--quick``: one repetition, no default-guess baseline.

Timings are wall-clock on a shared 2-core machine: run it on a quiet one and read the ranges,
not the third digit. ``python -m deploy.benchmarks.planners`` prints the dict as JSON.
"""

from __future__ import annotations

import json
import time

import casadi as ca
import numpy as np

from common.ergodic import Basis, ergodic_metric, map_coefficients, validate_map
from common.mast import FINE_PITCH, FINE_SHAPE
from deploy.benchmarks.report import ratio, report
from services.coarse_planner.planner import CoarsePlanner, CoarsePlannerConfig
from services.fine_planner.planner import FinePlanner, FinePlannerConfig

TARGETS = {
    "coarse_cold_ms_p50": "<= 50",
    "coarse_warm_ms_p50": "<= 15",
    "fine_ms_p50": "<= 5",
    "coarse_ergodic_metric": "<= baseline_opti_ergodic_metric",
}


def coarse_prior(n: int = 100) -> np.ndarray:
    """Uniform Phi_c with two regions scaled by 50 (paper Sec. IV-B) [-]."""
    phi = np.ones((n, n))
    phi[15:35, 55:80] *= 50.0
    phi[60:85, 15:40] *= 50.0
    return phi


def add_spikes(phi: np.ndarray, rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    """`phi` plus n Gaussian detection spikes (sigma 3 cells) of height `scale` * max."""
    out = phi.copy()
    ii, jj = np.meshgrid(np.arange(phi.shape[0]), np.arange(phi.shape[1]), indexing="ij")
    for _ in range(n):
        ci = rng.uniform(0.1, 0.9) * phi.shape[0]
        cj = rng.uniform(0.1, 0.9) * phi.shape[1]
        out += scale * phi.max() * np.exp(-((ii - ci) ** 2 + (jj - cj) ** 2) / (2 * 3.0**2))
    return out


def fine_prior() -> np.ndarray:
    """Paper's initial Phi_f over (yaw, pitch), 1 deg cells (Sec. IV-C) [-]."""
    phi = np.ones(FINE_SHAPE)
    pitch = np.degrees(FINE_PITCH)  # cell centres [deg]
    phi[:, (pitch > -30) & (pitch < 0)] *= 500.0
    phi[:, (pitch > -50) & (pitch < -30)] *= 2000.0
    return phi


def opti_baseline(
    phi_c: np.ndarray,
    start: np.ndarray,
    cfg: CoarsePlannerConfig,
    guess: tuple[np.ndarray, np.ndarray] | None,
) -> tuple[float, float, int, str]:
    """Plain `casadi.Opti` transcription of the coarse problem; returns (ms, E, iters, status).

    Same dynamics, bounds, horizon, modes, h_k, Lambda_k and R as `CoarsePlanner`, written the
    obvious way: positions in metres, one cosine product per mode, MX, IPOPT defaults.
    """
    T = cfg.horizon
    length = cfg.workspace_m
    basis = Basis.for_box(length, cfg.n_modes)
    phi_k = map_coefficients(basis, validate_map(phi_c, cfg.map_shape))
    opti = ca.Opti()
    x = opti.variable(3, T + 1)
    u = opti.variable(2, T)
    opti.subject_to(x[:, 0] == start)
    for t in range(T):
        step = ca.vertcat(u[0, t] * ca.cos(x[2, t]), u[0, t] * ca.sin(x[2, t]), u[1, t])
        opti.subject_to(x[:, t + 1] == x[:, t] + step)
    m = cfg.margin_m
    opti.subject_to(opti.bounded(m, x[0, 1:], length[0] - m))
    opti.subject_to(opti.bounded(m, x[1, 1:], length[1] - m))
    opti.subject_to(opti.bounded(cfg.min_step_m, u[0, :], cfg.max_step_m))
    opti.subject_to(opti.bounded(-cfg.max_turn_rad, u[1, :], cfg.max_turn_rad))
    energy = 0
    for i in range(cfg.n_modes):
        for j in range(cfg.n_modes):
            f_k = ca.cos(i * np.pi * x[0, 1:] / length[0]) * ca.cos(
                j * np.pi * x[1, 1:] / length[1]
            )
            c_k = ca.sum2(f_k) / (T * basis.h_k[i, j])
            energy += basis.lambda_k[i, j] * (c_k - phi_k[i, j]) ** 2
    r_v, r_omega = cfg.control_weight
    opti.minimize(energy + r_v * ca.sumsqr(u[0, :]) + r_omega * ca.sumsqr(u[1, :]))
    if guess is not None:
        opti.set_initial(x, guess[0].T)
        opti.set_initial(u, guess[1].T)
    states, ms, iters, status = _solve(opti, x)
    return ms, ergodic_metric(basis, states[:2, 1:].T, phi_k), iters, status


def fine_opti_baseline(
    phi_f: np.ndarray, start: tuple[float, float], planner: FinePlanner, guess: np.ndarray | None
) -> tuple[float, float, int, str]:
    """Plain `casadi.Opti` transcription of the fine problem; returns (ms, E, iters, status).

    Same Eq. 4 as `FinePlanner` (E of the T image poses + R |u|^2, y_t = y_{t-1} + u_t, the
    same pose bounds and per-axis slew limits), written the obvious way: MX, one cosine
    product per mode, IPOPT defaults, the build paid on every solve.
    """
    cfg, basis = planner.config, planner.basis
    T = cfg.horizon
    phi_k = map_coefficients(basis, validate_map(phi_f, cfg.map_shape))
    start_a = np.asarray(start, dtype=float)
    lower, upper = planner._bounds(start_a)
    slew = np.radians(cfg.max_slew_deg)
    opti = ca.Opti()
    y = opti.variable(2, T)
    u = y - ca.horzcat(ca.DM(start_a), y[:, :-1])
    opti.subject_to(opti.bounded(lower[0], y[0, :], upper[0]))
    opti.subject_to(opti.bounded(lower[1], y[1, :], upper[1]))
    opti.subject_to(opti.bounded(-slew, ca.vec(u), slew))
    energy = 0
    for i in range(cfg.n_modes):
        for j in range(cfg.n_modes):
            f_k = ca.cos(basis.kappa_0[i] * (y[0, :] - basis.lower[0])) * ca.cos(
                basis.kappa_1[j] * (y[1, :] - basis.lower[1])
            )
            c_k = ca.sum2(f_k) / (T * basis.h_k[i, j])
            energy += basis.lambda_k[i, j] * (c_k - phi_k[i, j]) ** 2
    opti.minimize(energy + cfg.control_weight * ca.sumsqr(u))
    if guess is not None:
        opti.set_initial(y, guess.T)
    states, ms, iters, status = _solve(opti, y)
    return ms, ergodic_metric(basis, states.reshape(2, T).T, phi_k), iters, status


def _solve(opti: ca.Opti, var: ca.MX) -> tuple[np.ndarray, float, int, str]:
    """Solve a baseline with IPOPT's defaults (quiet); returns (``var``'s values, the last
    iterate's if IPOPT fails; solve ms; iterations; IPOPT's return status)."""
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
    t0 = time.perf_counter()
    try:
        states = opti.solve().value(var)
    except RuntimeError:
        states = opti.debug.value(var)
    ms = (time.perf_counter() - t0) * 1e3
    stats = opti.stats()
    iters, status = int(stats.get("iter_count", 0)), str(stats.get("return_status", ""))
    return np.asarray(states), ms, iters, status


def _p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def measure(seed: int = 0, repeats: int = 2, quick: bool = False) -> dict:
    """Measure the planners; see the module docstring. Returns a flat dict of numbers."""
    rng = np.random.default_rng(seed)
    prior = coarse_prior()
    maps = [prior, add_spikes(prior, rng, 4, 1.0), add_spikes(prior, rng, 6, 0.5)]
    starts = [
        np.array([rng.uniform(10, 90), rng.uniform(10, 90), rng.uniform(-np.pi, np.pi)])
        for _ in range(3)
    ]
    out: dict = {"seed": seed}

    t0 = time.perf_counter()
    coarse = CoarsePlanner()
    out["coarse_build_s"] = time.perf_counter() - t0
    cold, warm, warm_upd, energies, iters, warm_iters = [], [], [], [], [], []
    for rep in range(repeats):
        for phi in maps:
            for start in starts:
                plan = coarse.plan(phi, start)
                cold.append(plan.solve_ms)
                re = coarse.replan(phi, plan.states[1], steps_executed=1)
                warm.append(re.solve_ms)
                upd = add_spikes(phi, rng, 1, 1.0)
                warm_upd.append(coarse.replan(upd, re.states[1], steps_executed=1).solve_ms)
                if rep == 0:
                    energies.append(plan.ergodic_metric)
                    iters.append(plan.iterations)
                    warm_iters.append(re.iterations)
    out.update(
        coarse_cold_ms_p50=_p(cold, 50),
        coarse_cold_ms_p90=_p(cold, 90),
        coarse_warm_ms_p50=_p(warm, 50),
        coarse_warm_ms_p90=_p(warm, 90),
        coarse_warm_map_update_ms_p50=_p(warm_upd, 50),
        coarse_cold_iterations_mean=float(np.mean(iters)),
        coarse_warm_iterations_mean=float(np.mean(warm_iters)),
        coarse_ergodic_metric=float(np.mean(energies)),
    )

    two = CoarsePlanner(CoarsePlannerConfig(n_starts=2))
    ms2, e2 = [], []
    for phi in maps:
        for start in starts:
            plan = two.plan(phi, start)
            ms2.append(plan.solve_ms)
            e2.append(plan.ergodic_metric)
    out["coarse_2starts_cold_ms_p50"] = _p(ms2, 50)
    out["coarse_2starts_ergodic_metric"] = float(np.mean(e2))

    # Baseline: one start per map (it takes about a second each).
    cfg = coarse.config
    b_ms, b_e, b_it, d_ms, d_e, ours, ours_ms, ours_warm_ms = [], [], [], [], [], [], [], []
    for phi, start in zip(maps, starts, strict=True):
        guess = coarse.initial_guess(phi, start)
        ms, e, it, _ = opti_baseline(phi, start, cfg, guess)
        b_ms.append(ms)
        b_e.append(e)
        b_it.append(it)
        if not quick:
            ms, e, _, _ = opti_baseline(phi, start, cfg, None)
            d_ms.append(ms)
            d_e.append(e)
        plan = coarse.plan(phi, start)
        ours.append(plan.ergodic_metric)
        ours_ms.append(plan.solve_ms)
        ours_warm_ms.append(coarse.replan(phi, plan.states[1], steps_executed=1).solve_ms)
    out.update(
        coarse_cold_ms_baseline_cases=float(np.median(ours_ms)),
        coarse_warm_ms_baseline_cases=float(np.median(ours_warm_ms)),
    )
    out.update(
        baseline_opti_ms=float(np.median(b_ms)),
        baseline_opti_ergodic_metric=float(np.mean(b_e)),
        baseline_opti_iterations=float(np.mean(b_it)),
        baseline_opti_default_guess_ms=float(np.median(d_ms)) if d_ms else None,
        baseline_opti_default_guess_ergodic_metric=float(np.mean(d_e)) if d_e else None,
        coarse_ergodic_metric_baseline_cases=float(np.mean(ours)),
    )

    fine = FinePlanner()
    f_prior = fine_prior()
    f_maps = [f_prior, add_spikes(f_prior, rng, 2, 0.5), add_spikes(f_prior, rng, 3, 1.0)]
    f_starts = [(0.0, 0.0), (1.2, -0.5), (-2.0, -0.3), (0.4, -1.2)]
    fine.plan(0.0, 0.0, f_prior)  # build the 5-step NLP
    for steps in range(1, fine.config.horizon):
        fine.plan(0.0, 0.0, f_prior, steps=steps)  # and the shorter ones
    f_ms, f_re, f_e = [], [], []
    for _ in range(repeats):
        for phi in f_maps:
            for yaw, pitch in f_starts:
                fine_plan = fine.plan(yaw, pitch, phi)
                f_ms.append(fine_plan.solve_ms)
                f_e.append(fine_plan.ergodic_metric)
                f_re.append(fine.replan(fine_plan, 2, phi).solve_ms)
    out.update(
        fine_ms_p50=_p(f_ms, 50),
        fine_ms_p90=_p(f_ms, 90),
        fine_replan_ms_p50=_p(f_re, 50),
        fine_ergodic_metric=float(np.mean(f_e)),
        fine_n_starts=FinePlannerConfig().n_starts,
    )
    fb_ms, fb_e, fb_it, fo_ms, fo_e = [], [], [], [], []
    horizon = fine.config.horizon
    for phi in f_maps:
        for yaw, pitch in f_starts[: 2 if quick else 4]:
            fine_plan = fine.plan(yaw, pitch, phi)
            fo_ms.append(fine_plan.solve_ms)
            fo_e.append(fine_plan.ergodic_metric)
            p_k = map_coefficients(fine.basis, validate_map(phi, fine.config.map_shape))
            start = np.array([yaw, pitch])
            lower, upper = fine._bounds(start)
            fine_guess = fine._guesses(
                fine.basis, start, p_k, np.zeros_like(p_k), 1.0 / horizon, horizon, lower, upper,
                fine._slew,
            )[0]
            ms, e, it, _ = fine_opti_baseline(phi, (yaw, pitch), fine, fine_guess)
            fb_ms.append(ms)
            fb_e.append(e)
            fb_it.append(it)
    out.update(
        fine_ms_baseline_cases=float(np.median(fo_ms)),
        fine_ergodic_metric_baseline_cases=float(np.mean(fo_e)),
        baseline_fine_opti_ms=float(np.median(fb_ms)),
        baseline_fine_opti_ergodic_metric=float(np.mean(fb_e)),
        baseline_fine_opti_iterations=float(np.mean(fb_it)),
    )
    out["targets"] = TARGETS
    return out


def run(argv: list[str] | None = None) -> dict:
    """`measure` in the common shape of `report`."""
    flags = set(argv or [])
    if flags - {"--quick"}:
        raise SystemExit(f"bench planners: unknown options {sorted(flags)} (--quick)")
    quick = "--quick" in flags
    m = measure(repeats=1 if quick else 2, quick=quick)
    figures = {k: m[k] for k in (
        "coarse_cold_ms_p50", "coarse_warm_ms_p50", "coarse_cold_ms_baseline_cases",
        "coarse_warm_ms_baseline_cases", "coarse_ergodic_metric_baseline_cases",
        "fine_ms_p50", "fine_ms_baseline_cases", "fine_ergodic_metric_baseline_cases",
    )}
    raw = {k: m[k] for k in (
        "baseline_opti_ms", "baseline_opti_ergodic_metric", "baseline_opti_iterations",
        "baseline_fine_opti_ms", "baseline_fine_opti_ergodic_metric",
    )}
    ratios = {
        "coarse_cold_over_opti": ratio(
            m["coarse_cold_ms_baseline_cases"], m["baseline_opti_ms"], "<= 0.025"
        ),
        "coarse_warm_over_opti": ratio(
            m["coarse_warm_ms_baseline_cases"], m["baseline_opti_ms"], "<= 0.01"
        ),
        "coarse_metric_over_opti": ratio(
            m["coarse_ergodic_metric_baseline_cases"], m["baseline_opti_ergodic_metric"], "<= 1.0"
        ),
        "fine_over_opti": ratio(
            m["fine_ms_baseline_cases"], m["baseline_fine_opti_ms"], "<= 0.1"
        ),
        "fine_metric_over_opti": ratio(
            m["fine_ergodic_metric_baseline_cases"], m["baseline_fine_opti_ergodic_metric"],
            "<= 1.0",
        ),
    }
    return report("planners", figures, raw, ratios, m)


if __name__ == "__main__":
    import sys

    print(json.dumps(run(sys.argv[1:]), default=float))
