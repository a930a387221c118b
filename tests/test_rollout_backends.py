"""The compiled rollout against CasADi's virtual machine (the fallback without a C compiler).

Both run the same CasADi functions of :mod:`coopctl.kernel`; the C driver and
the Python fallback loop over them separately, so these tests pin the loops:
continuous, sampled (zero-order hold) and delayed rollouts must agree to
1e-10 in every recorded state and margin.
"""

from importlib import resources

import numpy as np
import pytest

from coopctl.config import load_experiment
from coopctl.native import DRIVER_FILES, generated_source
from coopctl.plants.rod.constraints import ConstraintSet
from coopctl.plants.rod.control_laws import controller_vector
from coopctl.rollout import DelayLine, Rollout


def _rollout(paper_dir, name, h):
    exp = load_experiment(paper_dir / name)
    cset = ConstraintSet.build(exp.constraints, exp.model)
    pc = controller_vector(exp.controller, exp.model)
    r = Rollout(exp.model.vector(), pc, cset.vector(), h)
    if r._native is None:
        pytest.skip("no C compiler: nothing to compare the fallback against")
    return exp, r


def _vm(r: Rollout) -> Rollout:
    vm = Rollout(r.pm, r.pc, r.pk, r.h)
    vm._native = None
    return vm


@pytest.mark.parametrize("case", ["feedforward.toml", "rg.toml", "no_rg.toml"])
def test_continuous_rollout_compiled_equals_fallback(paper_dir, case):
    # no_rg.toml reaches the ground: the substep and contact branches run too
    exp, r = _rollout(paper_dir, case, 0.01)
    s0, v = exp.initial.vector(), exp.reference.vector()
    fast = r.run(s0, v, 700, record=True)
    slow = _vm(r).run(s0, v, 700, record=True)
    assert fast.steps == slow.steps == 700
    np.testing.assert_allclose(fast.states, slow.states, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(fast.margins, slow.margins, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(fast.min_margins, slow.min_margins, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("certify", [False, True])
def test_a_nan_margin_is_a_violation(paper_dir, certify):
    """A prediction that produces NaN (here a NaN rate in the start state) is inadmissible: every
    comparison with NaN is false, so the driver must count it as a violation, not skip it."""
    exp, r = _rollout(paper_dir, "rg.toml", 0.005)
    s0 = exp.initial.vector().copy()
    s0[3] = np.nan
    res = r.run(s0, exp.reference.vector(), 100, stop_on_violation=True, certify=certify)
    assert not res.admissible and res.steps == 1
    assert np.any(res.min_margins < 0)


@pytest.mark.parametrize("delay", [0, 1, 3])
@pytest.mark.parametrize("noisy", [False, True])
def test_sampled_delayed_rollout_compiled_equals_fallback(paper_dir, delay, noisy):
    exp, r = _rollout(paper_dir, "feedforward.toml", 0.00025)
    s0, v = exp.initial.vector(), exp.reference.vector()
    n_samples, n_sub = 400, 2
    noise = np.random.default_rng(3).normal(0.0, 1e-3, (n_samples, 7)) if noisy else None
    w0 = np.array([0.5, 0.0, 0.0, 0.0])
    fast_line, slow_line = DelayLine(delay, w0), DelayLine(delay, w0)
    fast = r.run_sampled(s0, v, n_samples, n_sub, fast_line, noise)
    slow = _vm(r).run_sampled(s0, v, n_samples, n_sub, slow_line, noise)
    assert fast.steps == slow.steps == n_samples * n_sub
    np.testing.assert_allclose(fast.states, slow.states, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(fast.margins, slow.margins, rtol=1e-10, atol=1e-10)
    # the FIFO is carried across calls identically (head and contents)
    assert fast_line.pos == slow_line.pos
    np.testing.assert_allclose(fast_line.buffer, slow_line.buffer, rtol=1e-10, atol=1e-10)



def test_reference_rhs_compiled_equals_the_closed_loop(paper_dir):
    """The reference integrator's compiled right-hand side and Jacobian against the closed loop's own
    CasADi functions (VM), in flight, on the ground at pi (contact branch) and saturating (no_rg)."""
    from coopctl.kernel import closed_loop_rhs, closed_loop_rhs_jacobian_function
    from coopctl.params import ClosedLoopParams
    from coopctl.plants.rod.model import IA
    from coopctl.rollout import ReferenceRhs
    from coopctl.simulation import simulate

    exp = load_experiment(paper_dir / "no_rg.toml")
    p = ClosedLoopParams.from_experiment(exp)
    v = exp.reference.vector()
    compiled = ReferenceRhs(v, p.pm, p.pc)
    if compiled._native is None:
        pytest.skip("no C compiler: nothing to compare the fallback against")
    traj = simulate(exp)
    states = traj.states[:: len(traj.t) // 40]
    assert np.any(states[:, IA] == np.pi)  # the rod came to rest on the ground
    f, jac = closed_loop_rhs(), closed_loop_rhs_jacobian_function()
    for s in states:
        got_f, got_J = compiled(s)
        np.testing.assert_allclose(got_f, np.asarray(f(s, v, p.pm, p.pc)).ravel(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got_J, np.asarray(jac(s, v, p.pm, p.pc)), rtol=1e-12, atol=1e-12)
    compiled._native = None  # the VM path of the same class
    vm_f, vm_J = compiled(states[3])
    np.testing.assert_allclose(vm_f, np.asarray(f(states[3], v, p.pm, p.pc)).ravel(), rtol=0, atol=0)
    np.testing.assert_allclose(vm_J, np.asarray(jac(states[3], v, p.pm, p.pc)), rtol=0, atol=1e-13)
    with pytest.raises(ValueError, match="pm has 14 values, expected 15"):
        ReferenceRhs(v, p.pm[:14], p.pc)


@pytest.mark.parametrize("law", ["feedforward", "nominal"])
def test_law_specialized_fsal_step_is_the_general_one(paper_dir, law):
    """The driver runs the FSAL step specialized to the thrust law that pc names (the other law's
    branches folded away), with what depends on (v, pm, pc, pk, h) alone computed once per rollout
    (``hoisted_fsal_functions``): at 300 random states, references, rates, regimes and step lengths,
    the general, the specialized and the hoisted function give the same numbers, bit for bit (up to
    the sign of a zero); both torque regimes and both branches of the phi functions occur."""
    from coopctl.kernel import first_stage_function, fsal_step_function, hoisted_fsal_functions

    exp = load_experiment(paper_dir / "rg.toml", [f"controller.thrust_law='{law}'"])
    cset = ConstraintSet.build(exp.constraints, exp.model)
    pm, pc, pk = exp.model.vector(), controller_vector(exp.controller, exp.model), cset.vector()
    general, special, first = fsal_step_function(), fsal_step_function(law), first_stage_function()
    pre, hoisted = hoisted_fsal_functions(law)
    rng = np.random.default_rng(3)
    regimes, taylor = set(), 0
    for i in range(300):
        s = np.array([rng.uniform(-2, 2), rng.uniform(-1, 1), rng.uniform(0.05, 3.1), rng.uniform(-2, 2),
                      rng.uniform(-1, 4), rng.uniform(-20, 20), 0.0])
        v = np.array([rng.uniform(-2, 2), rng.uniform(0.3, 2.8)])
        # lambda h about 14 and 0.25 at 5 ms; at 20 us the saturated regime takes the phi's Taylor branch
        h = (0.005, 0.001, 2e-5)[i % 3]
        f0, lam, mode = first(s, v, pm, pc)
        regimes.add(float(mode))
        taylor += float(lam) * h < 1e-2
        args = (s, v, pm, pc, pk, h, f0, lam, mode)
        expected = general(*args)
        for a, b, c in zip(expected, special(*args), hoisted(*args, pre(v, pm, pc, pk, h)), strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b))
            assert np.array_equal(np.asarray(a), np.asarray(c))
    assert regimes == {-1.0, 0.0, 1.0}
    assert taylor > 0
    with pytest.raises(ValueError, match="law = 'bang_bang'"):
        fsal_step_function("bang_bang")
    with pytest.raises(ValueError, match="law = 'bang_bang'"):
        hoisted_fsal_functions("bang_bang")


def test_admissible_is_the_rollouts_verdict(paper_dir):
    """``Rollout.admissible`` (the governors' path, no result object) gives ``run``'s verdict and step
    count, compiled and on the VM (the finite-horizon verdict there: the terminal condition is refused
    on the VM), accepting and rejecting; a wrong shape is refused as by ``run``."""
    exp, r = _rollout(paper_dir, "rg.toml", 0.005)
    vm = _vm(r)
    s0 = exp.initial.vector()
    verdicts = set()
    for i, alpha in enumerate(np.linspace(1.2, 2.9, 7)):
        v = np.array([0.3, alpha])
        for roll in (r, vm) if i % 2 == 0 else (r,):  # the VM path at every other reference (it is slow)
            for certify in (False, True) if roll is r else (False,):
                full = roll.run(s0, v, 600, stop_on_violation=True, certify=certify)
                assert roll.admissible(s0, v, 600, certify=certify) == full.admissible
                assert roll.last_steps == full.steps
                verdicts.add(full.admissible)
    assert verdicts == {True, False}
    with pytest.raises(ValueError, match="shape"):
        r.admissible(s0[:6], np.array([0.3, 2.0]), 10)
    with pytest.raises(ValueError, match="terminal condition"):
        vm.admissible(s0, np.array([0.3, 2.0]), 10, certify=True)


def test_the_driver_is_every_native_c_file_in_its_join_order():
    """The C driver's files by job: every ``*.c`` of ``coopctl/native/`` is joined (none forgotten, none
    twice), each opens with a comment naming itself and its job, and the built source holds them in the
    order of ``DRIVER_FILES`` (the dependency order: one translation unit, cross-file statics)."""
    folder = resources.files("coopctl.native")
    on_disk = sorted(p.name for p in folder.iterdir() if p.name.endswith(".c"))
    assert sorted(DRIVER_FILES) == on_disk and len(set(DRIVER_FILES)) == len(DRIVER_FILES)
    texts = [folder.joinpath(name).read_text() for name in DRIVER_FILES]
    for name, text in zip(DRIVER_FILES, texts, strict=True):
        assert text.startswith(f"/* {name} -- "), name
    source = generated_source()
    positions = [source.index(text) for text in texts]
    assert positions == sorted(positions)
