"""Random stable linear plants (:func:`coopctl.plants.linear.linear_plant`) under every governor, compiled.

A hypothesis property (derandomized; :data:`EXAMPLES` examples and two of 8 states): a random plant of 2-8 states,
1-3 references and as many to 3 inputs, stabilized by an LQR gain, its time scaled so its slowest closed-loop
pole is at -1/s; box bounds on its states and inputs around the start (at rest at a random reference) at a
random fraction of the excursion the step to the desired reference makes without a governor, some of them
left infinite.  Each example runs the bisection RG, both ERGs (``dsm = "trajectory"`` and ``"lyapunov"``),
the MPC (its constant decision, and its sequence linearized at the state) and no governor through
:func:`coopctl.simulation.simulate` (``COOPCTL_BACKEND=native``: the compiled general kernel, never the VM).
Judged here, in numpy and not by the run's own margins:

- the recorded states follow the exact solution of the linear loop (``expm``) between grid points (to the
  RK4 kernel's accuracy, 1e-4 of the states' size), so the judge reads the plant's true motion;
- every state bound on every recorded state, and every input bound on the input the test computes
  (``u = Mu v + K (Mx v - x)``, ``Mx, Mu`` solved here) with the reference applied before and after every grid
  point (both sides of every reference switch): 0 violations for each governor;
- checks that can fail: without a governor a fair share of the examples violates, and each governor moves the
  applied reference towards its target in most examples.
"""

from __future__ import annotations

import contextlib
import os
import time

import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from coopctl.config import parse_experiment
from coopctl.plants.linear import linear_plant
from coopctl.plants.registry import REGISTRY, register
from coopctl.simulation import simulate
from coopctl.spec import ConfigError

EXAMPLES = 15
"""Examples of the property test (each runs every governor on one plant, compiled once)."""
GOVERNORS = {
    "bisection": {"kind": "bisection"},
    "erg_trajectory": {"kind": "erg", "erg": {"dsm": "trajectory"}},
    "erg_lyapunov": {"kind": "erg", "erg": {"dsm": "lyapunov"}},
    "mpc": {"kind": "mpc"},
    "mpc_sequence": {"kind": "mpc", "mpc": {"decision": "sequence", "linearize_at": "state"}},
}
STEP, DURATION, HORIZON = 0.01, 8.0, 10.0
RESULTS: list[dict] = []
"""Filled by the property test, read by the tests after it (one xdist group: one worker, in order)."""


def _case(n: int, m: int, p: int, seed: int):
    """A random plant (its data, bounds, start and desired reference) of n states, m references, p inputs."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, p))
    R = np.eye(p) * 10.0 ** rng.uniform(-1, 1)
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(n), R)
    K = np.linalg.solve(R, B.T @ P)
    eig = np.linalg.eigvals(A - B @ K)
    c = 1.0 / float(-eig.real.max())  # the slowest closed-loop pole at -1/s: A and B scaled, K kept
    fastest = float(np.abs(eig).max()) * c
    outputs = [int(i) for i in rng.choice(n, size=m, replace=False)]
    return c * A, c * B, K, outputs, fastest, rng


def _steady(A, B, outputs):
    """The test's own steady pair: ``A Mx + B Mu = 0``, ``Mx[outputs] = I`` (least squares, minimum norm)."""
    n, p = B.shape
    m = len(outputs)
    C = np.zeros((m, n))
    C[np.arange(m), outputs] = 1.0
    M = np.block([[A, B], [C, np.zeros((m, p))]])
    sol = np.linalg.pinv(M) @ np.vstack([np.zeros((n, m)), np.eye(m)])
    return sol[:n], sol[n:]


def _free_response(A, B, K, Mx, Mu, x0, r, t):
    """States (T, n) and inputs (T, p) of the loop under the constant reference r from x0, exactly (expm)."""
    Acl = A - B @ K
    xs = Mx @ r
    X = np.array([xs + scipy.linalg.expm(Acl * ti) @ (x0 - xs) for ti in t])
    U = (Mu @ r)[None] + (K @ ((Mx @ r)[None] - X).T).T
    return X, U


@st.composite
def plants(draw):
    n = draw(st.integers(2, 8))
    m = draw(st.integers(1, min(3, n)))
    p = draw(st.integers(m, 3))
    return n, m, p, draw(st.integers(0, 2**31 - 1))


def _build(n, m, p, seed):
    A, B, K, outputs, fastest, rng = _case(n, m, p, seed)
    if fastest > 100.0:  # a stiffness ratio beyond 100: the RK4 substeps of a 0.01 s step grow; drawn again
        return None
    Mx, Mu = _steady(A, B, outputs)
    v0 = rng.uniform(-0.5, 0.5, size=m)
    d = rng.normal(size=m)
    r = v0 + d / np.linalg.norm(d) * rng.uniform(0.8, 2.0)
    x0 = Mx @ v0
    t = np.arange(0.0, DURATION + STEP / 2, STEP)
    X, U = _free_response(A, B, K, Mx, Mu, x0, r, t)
    q0 = np.concatenate([x0, Mu @ v0])
    Q = np.hstack([X, U])
    reach = np.maximum(np.abs(Q - q0).max(axis=0), 1e-3)
    upper = q0 + rng.uniform(0.3, 1.3, size=n + p) * reach + 0.05
    lower = q0 - rng.uniform(0.3, 1.3, size=n + p) * reach - 0.05
    upper[rng.uniform(size=n + p) < 0.25] = np.inf
    lower[rng.uniform(size=n + p) < 0.25] = -np.inf
    if not np.isfinite(np.concatenate([upper, lower])).any():
        upper[0] = q0[0] + 0.5 * reach[0] + 0.05
    name = f"random_linear_{n}_{m}_{p}_{seed}"
    plant = linear_plant(name, A, B, K, outputs, state_lower=lower[:n], state_upper=upper[:n],
                         input_lower=lower[n:], input_upper=upper[n:], initial=x0, reference=r)
    return {"name": name, "plant": plant, "A": A, "B": B, "K": K, "outputs": outputs, "Mx": Mx, "Mu": Mu,
            "x0": x0, "r": r, "v0": v0, "lower": lower, "upper": upper}


def _experiment(case, governor):
    return parse_experiment({
        "plant": {"kind": case["name"]},
        "governor": {**governor, "terminal_condition": False, "horizon": HORIZON, "prediction_step": STEP},
        "simulation": {"duration": DURATION, "step": STEP, "output_step": STEP}})


def _judged(case, traj):
    """The smallest judged margin of a run, its exact-motion error and the applied reference's progress."""
    A, B, K, Mx, Mu = (case[k] for k in ("A", "B", "K", "Mx", "Mu"))
    X, V = np.asarray(traj.states, dtype=float), np.asarray(traj.applied, dtype=float)
    n = A.shape[0]
    # the plant's motion: over each step the loop under one reference (the one applied from its start)
    Acl = A - B @ K
    Ad = scipy.linalg.expm(Acl * STEP)
    motion = np.inf
    for Vstep in (V[:-1], V[1:]):  # whichever pairing the recorder uses: the exact solution must match one
        xs = Vstep @ Mx.T
        pred = xs + (X[:-1] - xs) @ Ad.T
        motion = min(motion, float(np.abs(pred - X[1:]).max()))
    # the margins: states as recorded, inputs with the reference before and after each grid point
    lo, hi = case["lower"], case["upper"]
    V_next = np.vstack([V[1:], V[-1:]])
    g = [X - lo[:n], hi[:n] - X]
    for W in (V, V_next):
        U = W @ Mu.T + (W @ Mx.T - X) @ K.T
        g += [U - lo[n:], hi[n:] - U]
    margins = np.hstack(g)
    judged = float(margins[np.isfinite(margins)].min())
    target = traj.target if traj.target is not None else case["r"]
    start = np.linalg.norm(case["v0"] - target)
    progress = (start - np.linalg.norm(V[-1] - target)) / start if start > 0 else 1.0
    return judged, motion, float(progress)


@contextlib.contextmanager
def _registered(plant):
    """The plant registered by its name for the duration (the registry is the process's: left as found)."""
    register(plant)
    try:
        yield plant
    finally:
        REGISTRY.pop(plant.name, None)


@pytest.fixture(autouse=True)
def _compiled(monkeypatch):
    monkeypatch.setenv("COOPCTL_BACKEND", "native")  # compiled, or an error: never the VM


@pytest.mark.xdist_group("linear_property")
@settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(dims=plants())
@example(dims=(8, 3, 3, 0))  # the largest plant, always: 8 states, 3 references, 3 inputs
@example(dims=(8, 1, 2, 7))
def test_governors_keep_random_linear_plants_admissible(dims):
    """0 violations, judged in numpy, for each governor on a random stable linear plant (see the module)."""
    case = _build(*dims)
    assume(case is not None)
    with _registered(case["plant"]):
        _property_example(dims, case)


def _property_example(dims, case):
    t0 = time.perf_counter()
    row = {"dims": dims}
    try:
        free = simulate(_experiment(case, {"kind": "none"}))
    except ConfigError:  # the steady set empty after the governor's inset: drawn again
        assume(False)
    row["none"] = _judged(case, free)
    for label, governor in GOVERNORS.items():
        traj = simulate(_experiment(case, governor))
        judged, motion, progress = _judged(case, traj)
        # RK4 at |lambda h_sub| <= 0.2 errs by about 3e-6 of a mode's size per substep (kernel.RK4_STEP_BOUND)
        assert motion < 1e-4 * max(1.0, float(np.abs(traj.states).max())), (label, motion)
        assert judged >= 0.0, (label, dims, judged)
        row[label] = (judged, motion, progress)
    row["wall_s"] = time.perf_counter() - t0
    RESULTS.append(row)
    print(f"{dims}: judged min margin " + ", ".join(f"{k} {row[k][0]:.3g}" for k in ("none", *GOVERNORS))
          + f" ({row['wall_s']:.2f} s)")


@pytest.mark.xdist_group("linear_property")
def test_without_a_governor_the_examples_violate():
    """The judge can fail: without a governor at least a third of the property test's examples violate."""
    if not RESULTS:
        pytest.skip("the property test did not run in this session")
    violated = [row["none"][0] < 0 for row in RESULTS]
    print(f"{len(RESULTS)} examples, {sum(violated)} violate without a governor; min judged margin per governor: "
          + ", ".join(f"{k} {min(row[k][0] for row in RESULTS):.3g}" for k in GOVERNORS))
    assert np.mean(violated) >= 1 / 3


@pytest.mark.xdist_group("linear_property")
@pytest.mark.parametrize("label", list(GOVERNORS))
def test_the_governors_move_towards_their_targets(label):
    """Each governor brought the applied reference at least 5 % of the way to its target (in 8 s) in 3/4
    of the examples (a governor that holds v0 keeps every margin, and is caught here)."""
    if not RESULTS:
        pytest.skip("the property test did not run in this session")
    progress = np.array([row[label][2] for row in RESULTS])
    print(f"{label}: progress towards the target {np.round(progress, 2).tolist()}")
    assert np.mean(progress > 0.05) >= 0.75, progress


def test_the_linear_family_refuses_bad_data_in_one_line():
    """The factory's checks: a feedback that does not stabilize, outputs no steady state sets, no bound."""
    A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    with pytest.raises(ValueError, match=r"A - B K has an eigenvalue with real part .* >= 0"):
        linear_plant("bad_k", A, B, np.array([[-1.0, 1.0]]), [0], state_upper=[1.0, np.inf])
    with pytest.raises(ValueError, match=r"no steady state sets the outputs \[1\]"):
        linear_plant("bad_out", A, B, np.array([[1.0, 2.0]]), [1], state_upper=[1.0, np.inf])
    with pytest.raises(ValueError, match=r"no finite bound"):
        linear_plant("no_bound", A, B, np.array([[1.0, 2.0]]), [0])
    cls = linear_plant("fine", A, B, np.array([[1.0, 2.0]]), [0], state_upper=[1.0, np.inf])
    with pytest.raises(ConfigError, match=r"^constraints.x0_max: expected a number"):
        cls.Constraints(x0_max="high")
    assert os.environ.get("COOPCTL_BACKEND") == "native"


@pytest.mark.parametrize(("table", "text"), [
    ({"kind": "erg", "erg": {"state_weights": [1.0] * 6}},
     "governor.erg.state_weights: plant 'rod' takes governor.erg.lyapunov_weights"),
    ({"kind": "mpc", "mpc": {"weights": [1.0, 2.0]}},
     "governor.mpc.weights: plant 'rod' takes governor.mpc.weight_x and governor.mpc.weight_alpha"),
])
def test_the_general_weights_on_the_rod_are_refused_in_one_line(table, text):
    with pytest.raises(ConfigError) as err:
        parse_experiment({"governor": table})
    assert text in str(err.value) and "\n" not in str(err.value)


def test_the_weights_of_a_linear_plant_are_checked_in_one_line():
    A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    cls = linear_plant("weights_checked", A, B, np.array([[1.0, 2.0]]), [0], state_upper=[1.0, np.inf])
    with _registered(cls):
        _check_weights_of(cls)


def _check_weights_of(cls):
    for table, text in (({"kind": "erg", "erg": {"dsm": "lyapunov", "state_weights": [1.0]}},
                         "governor.erg.state_weights = [1.0]: allowed 2 numbers > 0, one per state of plant "
                         "'weights_checked'"),
                        ({"kind": "erg", "erg": {"dsm": "lyapunov", "grid_points": 9}},
                         "governor.erg.grid_points: the rod's table of P over alpha_v; plant 'weights_checked' needs "
                         "none"),
                        ({"kind": "mpc", "mpc": {"weights": [1.0, 1.0]}},
                         "governor.mpc.weights = [1.0, 1.0]: allowed 1 numbers > 0, one per reference of plant "
                         "'weights_checked'")):
        with pytest.raises(ConfigError) as err:
            parse_experiment({"plant": {"kind": "weights_checked"}, "governor": {**table, "terminal_condition": False}})
        assert text in str(err.value) and "\n" not in str(err.value)
    exp = parse_experiment({"plant": {"kind": "weights_checked"}, "governor": {
        "kind": "erg", "terminal_condition": False, "erg": {"dsm": "lyapunov", "state_weights": [2.0, 1.0]}}})
    assert exp.governor.options["erg"].state_weights == (2.0, 1.0)


def test_the_linear_lyapunov_update_is_its_oracle():
    """``coop_lyapunov_affine_update`` (native/erg.c) against its Python oracle (tests/oracles/erg.py): the same
    decisions, applied references, back-offs and DSMs, bit for bit, along a whole run of a random 3-reference plant
    and on 300 random states and references."""
    from oracles.erg import AffineLyapunovOracle

    from coopctl.simulation import build_governor
    from governors.base import Status

    case = _build(5, 3, 3, 11)
    with _registered(case["plant"]):
        exp = _experiment(case, GOVERNORS["erg_lyapunov"])
        native, oracle_gov = build_governor(exp), build_governor(exp)
        oracle = AffineLyapunovOracle(oracle_gov)
        traj = simulate(exp)
        rng = np.random.default_rng(5)
        target = native.target(case["r"])
        states = [*traj.states[:: int(round(0.2 / STEP))], *(case["x0"] + rng.normal(scale=0.2, size=(300, 5)))]
        v = case["v0"]
        accepted = 0
        for i, s in enumerate(states):
            if i >= len(traj.states[:: int(round(0.2 / STEP))]):
                v = case["v0"] + rng.normal(scale=0.3, size=3)
            backoff = float(rng.uniform(0.01, 1.0)) if i % 7 else 1.0
            for gov in (native, oracle_gov):
                gov.v, gov.backoff = np.array(v, dtype=float), backoff
            info = native._update(0.0, s, target)
            ok, delta = oracle.update(s, target)
            assert (info.status == Status.HOLD) == (not ok)
            assert info.extra["delta"] == delta
            assert np.array_equal(native.v, oracle_gov.v) and native.backoff == oracle_gov.backoff
            accepted += ok
            v = native.v
    assert 0 < accepted < len(states)
