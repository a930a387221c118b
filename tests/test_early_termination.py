"""The terminal condition (issue 28): a prediction is admissible only if it enters the certified
invariant set of its reference within the horizon, every margin kept up to entry; it stops there.

``GovernorContext.admissible`` checks it (the equilibrium's Lyapunov ellipsoid,
``coopctl/native/certificate.c``).  Here random (state, reference) pairs of the governor property tests'
distribution are checked twice: with the terminal condition, and by a plain prediction of 5 horizons
(75 s).  A pair the terminal condition accepts must keep every margin over those 5 horizons: no
violation after entry; and every pair the plain 15 s prediction rejects is rejected.
The pairs: the prediction model of ``rg.toml`` (either thrust law) with its
masses and T_max drawn from the robust box (and from T_max up to 5 N), for a third of the plants
with the controller designed for a T_max 0-20 % lower than the model's (a ``prediction_model`` or
``controller_model`` override: such a loop can rest near its mapping's saturation, where the
certificate once accepted what the full prediction rejects); the state an admissible
rest equilibrium (the property tests' start) moved by a transient (velocities, attitude error,
inclination offset); the reference a candidate of the bisection, ``v0 + c (r - v0)`` with the desired
``r`` from the property tests (alpha in [0, pi], x in [-2, 2]) and c in [0, 1].  500 pairs run by
default; ``pytest -m slow`` runs 10,000 for each of two seeds.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from coopctl.config import load_experiment
from coopctl.plants.rod.constraints import ConstraintSet
from coopctl.plants.rod.control_laws import controller_vector
from coopctl.plants.rod.equilibria import equilibrium_state
from coopctl.rollout import Rollout
from coopctl.spec import ConfigError

HORIZON_STEPS = 1500
"""15 s at the governors' 10 ms prediction step."""


def _pairs(paper_dir, n: int, seed: int):
    """Yield (rollout, s, v) for n random pairs (see the module docstring)."""
    rng = np.random.default_rng(seed)
    bases = {law: load_experiment(paper_dir / "rg.toml", [f"controller.thrust_law='{law}'"])
             for law in ("feedforward", "nominal")}
    cache: dict[tuple, tuple] = {}
    i = produced = 0
    while produced < n:
        i += 1
        law = ("feedforward", "nominal")[i % 2]
        base = bases[law]
        # a handful of plants per law, reused (each new plant builds its constraint set and equilibria)
        key = (law, int(rng.integers(0, 12)))
        if key not in cache:
            prng = np.random.default_rng([seed, i % 2, key[1]])  # str hashes vary by process
            T_max = float(prng.uniform(0.68, 1.02)) if key[1] < 9 else float(prng.uniform(1.02, 5.0))
            scale = prng.uniform(0.8, 1.2, 3)
            m = base.model
            model = dataclasses.replace(m, T_max=T_max, m_a=m.m_a * scale[0], m_b=m.m_b * scale[1],
                                        m_s=m.m_s * scale[2])
            cset = ConstraintSet.build(base.constraints, model)
            estimate = model if key[1] % 3 else dataclasses.replace(model, T_max=T_max * prng.uniform(0.8, 1.0))
            pc = controller_vector(base.controller, estimate)
            cache[key] = (model, estimate, cset, Rollout(model.vector(), pc, cset.vector(), 0.01))
        model, estimate, cset, rollout = cache[key]
        lo, hi = cset.admissible_reference_alpha()
        a0 = lo + 2e-3 + rng.uniform() * (hi - lo - 4e-3)
        x0 = rng.uniform(-1.0, 1.0)
        try:
            s = equilibrium_state(np.array([x0, a0]), model, base.controller, estimate).copy()
        except ConfigError:  # the mismatched controller has no rest point there (its thrust saturates)
            continue
        # a transient: the states a governor sees between its updates
        s[1] += rng.normal(0.0, 0.2)
        s[2] += rng.normal(0.0, 0.03)
        s[3] += rng.normal(0.0, 0.2)
        s[4] += rng.normal(0.0, 0.05)
        s[5] += rng.normal(0.0, 0.5)
        s[2] = min(max(s[2], 1e-3), math.pi - 1e-3)
        r = np.array([rng.uniform(-2.0, 2.0), rng.uniform(0.0, math.pi)])
        v0 = np.array([x0, a0])
        c = rng.choice([rng.uniform(), rng.uniform() * 0.05, 1.0])
        produced += 1
        yield rollout, s, v0 + c * (r - v0)


def _check(paper_dir, n: int, seed: int) -> dict[str, int]:
    counts = {"pairs": 0, "admissible": 0, "certified_early": 0, "wrongly_accepted": 0, "not_entered": 0}
    for rollout, s, v in _pairs(paper_dir, n, seed):
        full = rollout.run(s, v, HORIZON_STEPS, stop_on_violation=True)
        cut = rollout.run(s, v, HORIZON_STEPS, stop_on_violation=True, certify=True)
        counts["pairs"] += 1
        counts["admissible"] += full.admissible
        counts["certified_early"] += cut.admissible and cut.steps < HORIZON_STEPS
        counts["not_entered"] += full.admissible and not cut.admissible
        if cut.admissible:
            # entered: the certified set must keep every margin after entry, here for 5 horizons
            long = rollout.run(s, v, 5 * HORIZON_STEPS, stop_on_violation=True)
            counts["wrongly_accepted"] += not long.admissible
        # a rejection by the margins is the full prediction's rejection, at the same step
        if not full.admissible:
            assert not cut.admissible and cut.steps == full.steps
    return counts


def _skip_without_compiler(paper_dir):
    exp = load_experiment(paper_dir / "rg.toml")
    r = Rollout(exp.model.vector(), controller_vector(exp.controller, exp.model),
                ConstraintSet.build(exp.constraints, exp.model).vector(), 0.01)
    if not r._native.compiled:
        pytest.skip("early termination is a feature of the compiled backend")


def test_no_violation_after_entry(paper_dir):
    _skip_without_compiler(paper_dir)
    counts = _check(paper_dir, 500, seed=1)
    assert counts["wrongly_accepted"] == 0, counts
    # the sample exercises both verdicts and the certificate (else it would prove nothing)
    assert counts["admissible"] > 100 and counts["pairs"] - counts["admissible"] > 100, counts
    assert counts["certified_early"] > 0.5 * counts["admissible"], counts


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 3])
def test_no_violation_after_entry_10000(paper_dir, seed):
    _skip_without_compiler(paper_dir)
    counts = _check(paper_dir, 10_000, seed=seed)
    print(counts)
    assert counts["wrongly_accepted"] == 0, counts


def test_certificate_stops_an_admissible_prediction_early_and_keeps_its_verdict(paper_dir):
    """At a reachable reference from rest, the certified rollout stops well before the horizon, and
    the state where it stopped is close to where the full prediction ends."""
    _skip_without_compiler(paper_dir)
    exp = load_experiment(paper_dir / "rg.toml")
    cset = ConstraintSet.build(exp.constraints, exp.model)
    r = Rollout(exp.model.vector(), controller_vector(exp.controller, exp.model), cset.vector(), 0.01)
    s0 = exp.initial.vector()
    v = np.array([0.2, 1.9])
    full = r.run(s0, v, HORIZON_STEPS, stop_on_violation=True)
    cut = r.run(s0, v, HORIZON_STEPS, stop_on_violation=True, certify=True)
    assert full.admissible and cut.admissible
    assert cut.steps < HORIZON_STEPS
    # stopped inside the certified ellipsoid: near the equilibrium, not merely early
    assert abs(cut.s_end[2] - full.s_end[2]) < 0.05 and abs(cut.s_end[0] - full.s_end[0]) < 0.05
    # with integral action the certificate is off (it leaves the integral state out)
    pc = controller_vector(dataclasses.replace(exp.controller, k_i=0.5), exp.model)
    ri = Rollout(exp.model.vector(), pc, cset.vector(), 0.01)
    assert ri.run(s0, v, HORIZON_STEPS, stop_on_violation=True, certify=True).steps == HORIZON_STEPS


def test_certificate_cache_changes_no_result(paper_dir):
    """Certificates are cached per (v, parameters): a rollout gives the same steps, margins and end state
    bit for bit whether its certificate was cached (by earlier rollouts with the same v) or set up afresh.
    On the test build (``cert_cache_clear`` empties the cache and counts its hits)."""
    _skip_without_compiler(paper_dir)
    from coopctl.native import library

    lib = library(test_build=True)
    clear = lib.cert_cache_clear
    pairs = list(_pairs(paper_dir, 150, seed=4))
    for rollout, _, _ in pairs:
        rollout._native = lib
    # two states per reference, so the second rollout of each v can find the first one's certificate
    rng = np.random.default_rng(5)
    jobs = []
    for rollout, s, v in pairs:
        s2 = s.copy()
        s2[1] += rng.normal(0.0, 0.05)
        jobs += [(rollout, s, v), (rollout, s2, v)]

    def result(job):
        res = job[0].run(job[1], job[2], HORIZON_STEPS, stop_on_violation=True, certify=True)
        return res.steps, res.admissible, res.s_end.tobytes(), res.min_margins.tobytes()

    fresh = []
    for job in jobs:
        clear()
        fresh.append(result(job))
    clear()
    warm = [result(job) for job in jobs]
    hits = clear()
    assert warm == fresh
    # not vacuous: certificates were reused, and they ended rollouts early
    assert hits > 50, hits
    assert sum(steps < HORIZON_STEPS and ok for steps, ok, *_ in warm) > 50


def test_cached_and_deferred_certificates_change_no_step(paper_dir):
    """The cache, the wait for the box and the nonlinear checks run when the prediction first reaches
    its level, and the quadratic form skipped outside the ellipsoid's bounding box (``native/certificate.c``)
    against certificates set up whole at step 100, checks included, never cached and tested by the
    quadratic form alone (flag bit 2, the reference): the same steps, margins and end state, bit for bit.
    Some certificates of these pairs halve their level in the checks (the modal P's first-order
    ellipsoid reaches where V stops decreasing along the nonlinear loop); flag bit 3 (checks started
    at 16 times the level, cached apart, unless the box caps it first) makes them halve it up to four
    times more: the deferred checks must then go on stepping to the halved level, and a certificate
    cached after its checks must keep that level.
    The flag bits and the counters are the test build's (``library(test_build=True)``)."""
    _skip_without_compiler(paper_dir)
    from coopctl.native import library

    lib = library(test_build=True)
    lib.cert_cache_clear()
    lib.cert_shrinks()

    def raw(rollout, s, v, flags):
        rollout._s0[:] = s
        rollout._v[:] = v
        k = lib.fn(*rollout._addr, rollout.h, HORIZON_STEPS, None, None, *rollout._out, flags)
        return k, rollout._s_end.tobytes(), rollout._gmin.tobytes()

    def stopped_early(res):
        return res[0] < HORIZON_STEPS and min(np.frombuffer(res[2])) >= 0

    early = 0
    for rollout, s, v in _pairs(paper_dir, 300, seed=6):
        for _ in range(2):  # the second time from the cache
            lazy = raw(rollout, s, v, 3)
            assert lazy == raw(rollout, s, v, 3 | 4)
        early += stopped_early(lazy)
    assert lib.cert_cache_clear() > 100
    assert early > 50
    lib.cert_shrinks()
    halved = early = back_to_plain = 0
    for rollout, s, v in _pairs(paper_dir, 400, seed=7):
        plain = raw(rollout, s, v, 3)
        plain_shrinks = lib.cert_shrinks()
        lazy = raw(rollout, s, v, 3 | 8)
        shrinks = lib.cert_shrinks()
        halved += shrinks - plain_shrinks
        assert lazy == raw(rollout, s, v, 3 | 4 | 8)
        assert lazy == raw(rollout, s, v, 3 | 8)  # its certificate from the cache, checked
        lib.cert_shrinks()  # (the two reference runs' own halvings: not the next pair's)
        early += stopped_early(lazy)
        # halved four times, back to the plain level: it went on stepping after the checks, to the plain stop
        back_to_plain += shrinks == plain_shrinks + 4 and lazy == plain and stopped_early(plain)
    # (measured: 107 extra halvings, 195 early stops, 3 back at the plain stop after exactly four: the
    # box caps most scaled levels, which then start at or near the plain one)
    assert halved > 30, halved
    assert early > 100, early
    assert back_to_plain > 2, back_to_plain
    assert lib.cert_cache_clear() > 100


def test_the_library_has_no_test_instrumentation(paper_dir):
    """The tests' instrumentation is the test build's alone (``COOP_TEST_BUILD``): the library has no
    counters, ignores flag bits 2 and 3, and computes what the test build computes, bit for bit."""
    _skip_without_compiler(paper_dir)
    from coopctl.native import library

    lib, test_lib = library(), library(test_build=True)
    assert lib.cert_cache_clear is None and lib.cert_shrinks is None
    assert not hasattr(lib.lib, "coop_cert_shrinks") and not hasattr(lib.lib, "coop_cert_cache_clear")
    assert hasattr(test_lib.lib, "coop_cert_shrinks")

    def raw(fn, rollout, s, v, flags):
        rollout._s0[:] = s
        rollout._v[:] = v
        k = fn(*rollout._addr, rollout.h, HORIZON_STEPS, None, None, *rollout._out, flags)
        return k, rollout._s_end.tobytes(), rollout._gmin.tobytes()

    early = 0
    for rollout, s, v in _pairs(paper_dir, 60, seed=8):
        plain = raw(lib.fn, rollout, s, v, 3)
        assert plain == raw(lib.fn, rollout, s, v, 3 | 4 | 8) == raw(test_lib.fn, rollout, s, v, 3)
        early += plain[0] < HORIZON_STEPS
    assert early > 10, early


def test_no_certificate_reaches_into_a_saturated_branch(paper_dir, monkeypatch):
    """The prediction model's T_max 0.95 N under a controller designed for 0.85 N rests near the mapping's
    saturation (theta request about 0.05 rad from -pi/2): without the branch margins the certificate
    accepted 12 of this run's candidates whose full prediction violates.  Every candidate the plain search
    accepts keeps every margin over 5 horizons, and every one the full prediction rejects is rejected."""
    _skip_without_compiler(paper_dir)
    from coopctl.simulation import simulate
    from governors.base import GovernorContext

    exp = load_experiment(paper_dir / "rg.toml", ["governor.prediction_model.T_max=0.95",
                                                  "governor.bisection.warm_start=false"])
    checks = []
    real = GovernorContext.admissible

    def admissible(self, s, v):
        ok = real(self, s, v)
        full = self.rollout.run(s, v, (5 if ok else 1) * self.horizon_steps, stop_on_violation=True)
        checks.append((ok, full.admissible))
        return ok

    monkeypatch.setattr(GovernorContext, "admissible", admissible)  # (the search calls it back)
    simulate(exp)
    assert len(checks) > 100
    assert all(full for ok, full in checks if ok)
    assert sum(ok for ok, _ in checks) > 20 and sum(not full for _, full in checks) > 20
