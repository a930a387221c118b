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
from coopctl.native.vm import VMKernels
from coopctl.plants.rod.constraints import ConstraintSet
from coopctl.plants.rod.control_laws import controller_vector
from coopctl.rollout import DelayLine, Rollout


def _rollout(paper_dir, name, h):
    exp = load_experiment(paper_dir / name)
    cset = ConstraintSet.build(exp.constraints, exp.model)
    pc = controller_vector(exp.controller, exp.model)
    r = Rollout(exp.model.vector(), pc, cset.vector(), h)
    if not r._native.compiled:
        pytest.skip("no C compiler: nothing to compare the fallback against")
    return exp, r


def _vm(r: Rollout) -> Rollout:
    vm = Rollout(r.pm, r.pc, r.pk, r.h)
    vm._native = VMKernels()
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
    if not compiled._native.compiled:
        pytest.skip("no C compiler: nothing to compare the fallback against")
    traj = simulate(exp)
    states = traj.states[:: len(traj.t) // 40]
    assert np.any(states[:, IA] == np.pi)  # the rod came to rest on the ground
    f, jac = closed_loop_rhs(), closed_loop_rhs_jacobian_function()
    for s in states:
        got_f, got_J = compiled(s)
        np.testing.assert_allclose(got_f, np.asarray(f(s, v, p.pm, p.pc)).ravel(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got_J, np.asarray(jac(s, v, p.pm, p.pc)), rtol=1e-12, atol=1e-12)
    compiled._native = VMKernels()  # the VM backend, the same class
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
    import casadi as ca

    from coopctl.kernel import _fsal_graph, first_stage_function, hoisted_fsal_functions

    def fsal_step_function(law=None):  # the unsplit FSAL step, the hoisted split's reference
        ins, outs = _fsal_graph(law, phi_by_regime=False)
        return ca.Function("fsal", ins, ca.cse(outs))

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
        _fsal_graph("bang_bang", phi_by_regime=False)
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


@pytest.mark.parametrize("case", ["rg.toml", "erg_trajectory.toml"])
def test_governed_run_on_the_vm_is_the_compiled_one(paper_dir, case):
    """The CasADi backend runs the same compiled search and ERG update over the VM's rollouts (called
    back): with the finite-horizon verdict (the VM has no terminal condition), the same decisions and
    rollout counts at every update as the compiled path, the applied references equal to 1e-9."""
    from coopctl.simulation import build_governor, simulate

    exp = load_experiment(paper_dir / case, ["simulation.duration=3.0", "governor.terminal_condition=false"])
    compiled, vm = build_governor(exp), build_governor(exp)
    if not compiled.context.rollout._native.compiled:
        pytest.skip("no C compiler: nothing to compare the fallback against")
    vm.context.rollout._native = VMKernels()
    assert not vm.context.compiled.checks_are_nominal_compiled()
    runs = [simulate(exp, governor=g) for g in (compiled, vm)]
    assert [u[2:] for u in runs[0].updates] == [u[2:] for u in runs[1].updates]
    np.testing.assert_allclose(runs[0].applied, runs[1].applied, rtol=0, atol=1e-9)


def test_every_entry_point_of_the_vm_backend_is_the_compiled_ones(paper_dir, monkeypatch):
    """The one seam (coopctl.native.kernels): margins in a batch and at one state, rest points in a batch
    and the linearization give the compiled library's numbers on the VM backend, to 1e-10."""
    import coopctl.rollout as rollout
    from coopctl.plants.rod.equilibria import equilibrium_state
    from coopctl.rollout import Linearizer, MarginsAt, margins_batch, rest_batch

    exp, r = _rollout(paper_dir, "rg.toml", 0.01)
    pm, pc, pk = r.pm, r.pc, r.pk
    S = r.run(exp.initial.vector(), exp.reference.vector(), 300, record=True).states[::30]
    v = exp.reference.vector()
    alphas = np.linspace(1.0, 2.5, 5)
    V = np.vstack([np.zeros(5), alphas])
    PM, PK = np.tile(pm, (5, 1)), np.tile(pk, (5, 1))
    s_eq = equilibrium_state(v, exp.model, exp.controller)

    def everything():
        return (margins_batch(S, v, pm, pc, pk), MarginsAt(pm, pc, pk)(S[3], v),
                *rest_batch(alphas, np.zeros(5), V, PM, pc, PK), *Linearizer(pm, pc, pk)(s_eq, v))

    compiled = everything()
    monkeypatch.setattr(rollout, "kernels", VMKernels)
    vm = everything()
    assert len(compiled) == len(vm) == 13
    for a, b in zip(compiled, vm, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


def test_the_algorithms_need_no_plant(tmp_path):
    """The governors' algorithms (ALGORITHM_FILES, in the driver's order) compile alone, without the
    generated CasADi code or the plant's size macros, under -std=c99 -Wall -Wextra -Werror: the CasADi
    backend's algorithms library, and what a plant other than the rod reuses unchanged."""
    import shutil
    import subprocess

    from coopctl.native import ALGORITHM_FILES, driver_source

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    assert [f for f in DRIVER_FILES if f in ALGORITHM_FILES] == list(ALGORITHM_FILES)
    source = tmp_path / "algorithms.c"
    source.write_text("#include <math.h>\n#include <float.h>\n#include <stddef.h>\n" + driver_source(ALGORITHM_FILES))
    text = source.read_text()
    assert "COOP_NS" not in text and "COOP_NG" not in text and "casadi" not in text
    proc = subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-c", str(source), "-o",
                           str(tmp_path / "a.o")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
