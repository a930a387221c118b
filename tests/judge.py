"""An independent judge of a run: every constraint recomputed from the recorded signals with the
test's own arithmetic, never with the project's margin function (``coopctl.plants.rod.constraints``).

The bounds come from their closed forms (section "Attainable Configurations of Equilibrium" and
PAPER_NOTES.md): alpha in [acos(c) + m, acos(-c) - m] with c = min(1, T_max / (M_a g)), and
|f_t| <= (1 - tangential_margin) T_max L; f_t, theta_d, beta_d and the input requests are
recomputed here with numpy from the recorded states and applied references (eqs. ftexplicit,
maptheta, gamma, u2control, u3, u1new / mapu1).  A loosened bound, a margin not applied or a
wrong margin in the library would show here even when every library margin is >= 0.
"""

from __future__ import annotations

import math

import numpy as np

# a tolerance for float round-off only: far below any margin the constraint set uses (0.02)
ROUND_OFF = 1e-9


def apparent_mass(p) -> float:
    """M_a = m_b d_G / L + m_a [kg] (section "Problem Statement")."""
    return p.m_b * p.d_G / p.L + p.m_a


def alpha_bounds(p, margin: float) -> tuple[float, float]:
    """The tightened attainable interval from its closed form acos(+-T_max / (M_a g))."""
    c = min(1.0, p.T_max / (apparent_mass(p) * p.g))
    return math.acos(c) + margin, math.acos(-c) - margin


def recompute_signals(exp, S: np.ndarray, V: np.ndarray) -> dict[str, np.ndarray]:
    """f_t, theta_d, beta_d, u2_request, u1 and u3_request from states S (n, 7) and references V (n, 2)."""
    k = exp.controller
    est = exp.controller_estimate
    p = exp.model
    x, xd, a, ad, b, bd, z = S.T
    integral = np.clip(k.k_i * z, -k.integral_limit, k.integral_limit)
    f_t = (k.k_palpha * (V[:, 1] - a) - k.k_valpha * ad
           + apparent_mass(est) * est.L * est.g * np.cos(a) + integral)
    gamma = math.pi / (2 * math.atan(k.epsilon * est.T_max * est.L))
    theta_d = np.clip(gamma * np.arctan(k.epsilon * f_t), -math.pi / 2, math.pi / 2)
    beta_d = theta_d + a
    u2_request = -k.k_pbeta * (b - beta_d) - k.k_vbeta * bd
    theta = b - a
    if k.thrust_law == "feedforward":
        U = min(est.T_max, p.T_max) * est.L
        with np.errstate(divide="ignore", invalid="ignore"):
            un = np.where(np.sin(theta) != 0, f_t / np.sin(theta), 0.0)  # no thrust at theta = 0
        u1 = np.clip(np.nan_to_num(un, nan=0.0), 0.0, U) / est.L
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            un = np.where(np.abs(f_t) < 1e-9, 1 / (gamma * k.epsilon), f_t / np.sin(theta_d))
        u1 = np.clip(un / est.L, 0.0, p.T_max)
    u_ff = k.k_px * (V[:, 0] - x) - k.k_vx * xd
    u3_request = u_ff - u1 * np.cos(b)
    return {"f_t": f_t, "theta_d": theta_d, "beta_d": beta_d, "u2_request": u2_request, "u1": u1,
            "u3_request": u3_request}


def judged_points(traj) -> tuple[np.ndarray, np.ndarray]:
    """(states, applied) on the fine grid plus, at each reference switch, the state with the new reference.

    The recorded ``applied[i]`` is the reference that drove the step ending at ``states[i]``; at a switch
    time ``t_k = i h`` the new reference ``applied[i + 1]`` acts on ``states[i]`` (f_t jumps there).
    """
    S, V = traj.states, traj.applied
    h = traj.experiment.fine_step
    idx = np.array([int(round(u[0] / h)) for u in traj.updates], dtype=int)
    idx = idx[idx + 1 < len(S)]
    return np.vstack([S, S[idx]]), np.vstack([V, V[idx + 1]])


def independent_margins(traj) -> dict[str, float]:
    """The smallest margin of each enabled constraint, recomputed independently (>= 0 means kept).

    Uses the *true plant* (``[model]``) for the bounds: a governor must keep the plant admissible.
    """
    exp = traj.experiment
    cfg, p = exp.constraints, exp.model
    S, V = judged_points(traj)
    sig = recompute_signals(exp, S, V)
    out: dict[str, float] = {}
    if cfg.alpha_bounds:
        lo, hi = alpha_bounds(p, cfg.alpha_margin)
        out["alpha_lower"] = float((S[:, 2] - lo).min())
        out["alpha_upper"] = float((hi - S[:, 2]).min())
    if cfg.tangential_force:
        limit = (1 - cfg.tangential_margin) * p.T_max * p.L
        out["tangential_force"] = float((limit - np.abs(sig["f_t"])).min())
    if cfg.input_requests:
        out["torque_request"] = float((p.tau_max - np.abs(sig["u2_request"])).min())
        out["force_request"] = float((p.F_max - np.abs(sig["u3_request"])).min())
    if cfg.x_bounds:
        out["x_lower"] = float((S[:, 0] - cfg.x_min).min())
        out["x_upper"] = float((cfg.x_max - S[:, 0]).min())
    return out


def assert_independently_safe(traj) -> None:
    """Every enabled constraint kept on the true plant, the rod never on the ground, the saturations held."""
    margins = independent_margins(traj)
    assert margins, "no constraint enabled: nothing to judge"
    bad = {k: v for k, v in margins.items() if v < -ROUND_OFF}
    assert not bad, bad
    alpha = traj.states[:, 2]
    assert np.all((alpha > 0.0) & (alpha < math.pi)), "the rod touched the ground"
    assert_saturations(traj)


def assert_saturations(traj) -> None:
    """The applied inputs the library reports stay within the saturations (1) of the plant."""
    from coopctl.kernel import SIGNAL_NAMES
    from coopctl.simulation import signals_at

    p = traj.experiment.model
    sig = dict(zip(SIGNAL_NAMES, signals_at(traj.states, traj.applied, traj.experiment).T, strict=True))
    assert np.all(sig["u1"] >= -ROUND_OFF) and np.all(sig["u1"] <= p.T_max + ROUND_OFF)
    assert np.all(np.abs(sig["u2"]) <= p.tau_max + ROUND_OFF)
    assert np.all(np.abs(sig["u3"]) <= p.F_max + ROUND_OFF)
    # and the library's f_t is the law's f_t (eq. ftexplicit), recomputed here
    own = recompute_signals(traj.experiment, traj.states, traj.applied)
    assert np.allclose(sig["f_t"], own["f_t"], rtol=0, atol=1e-9)
    assert np.allclose(sig["theta_d"], own["theta_d"], rtol=0, atol=1e-9)
    assert np.allclose(sig["u1"], own["u1"], rtol=0, atol=1e-9)
