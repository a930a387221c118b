"""Golden check of the governors: applied references, smallest margins and every update's decision.

The fixture ``tests/data/golden_governors.npz`` was recorded from the code before the governor
redesign was merged (issue 11; main at df952f9, the robust governors' review fixes included) with
``python tests/test_golden.py --write``.  The
redesign moved code, not arithmetic, so the bisection RG and the ERGs must reproduce it to 1e-12;
the MPC (OSQP, whose iterates are not bit-stable across builds) must take the same decisions with
trajectories within 1e-5.

Re-recorded since: the MPC cases (``python tests/test_golden.py --write PREFIX`` with ``paper-mpc``,
``suite-mpc`` and ``robust-mpc``), for issue 18, when OSQP began to solve the sequence QP in the
reference's increments and to check its termination every 10 iterations (not 25), a feasible
unconstrained minimizer became the answer without OSQP (it is the exact optimum; before, only when it
held the reference), and an OSQP answer that moves the reference by less
than min(eps, trust / 10) became a hold.  The QPs and their optima are the same; OSQP stops within eps
at another point.  Against the df952f9 recording: applied references moved by at most 4.7e-4
(constant decision, feedforward), 8.6e-2 (constant, nominal: one transient), 3.3e-2 and 1.4e-2
(sequence), 7.4e-4 (robust); smallest margins by at most 1.7e-3; rollouts 49 -> 47, 70 -> 64,
48 -> 49, 177 -> 81 and 36 -> 40.  Re-recorded once more (same cases, issue 18), when DAQP's dual
active set became the MPC's default QP solver: it returns the QPs' exact optima where OSQP stopped
within eps = 1e-4 (OSQP at eps = 1e-6 gives the paper case's settling time and smallest margin of
the new recording, 11.215 s and 0.00855).  Against the recording before it: applied references moved
by at most 5.9e-2 (constant and sequence, feedforward: a transient), 8.6e-2 (constant, nominal),
1.4e-2 (sequence, nominal), 8.0e-4 (robust); smallest margins by at most 3.9e-3; rollouts 47 -> 48,
64 -> 65, 49 -> 51, 81 -> 79 and 40 -> 36.  Re-recorded for issue 28 (the terminal condition): the
trajectory-ERG cases (``paper-erg_trajectory``, ``suite-erg-trajectory``, ``robust-erg``).  Each candidate's
prediction now stops where it enters its certified set, so its DSM is the smallest margin up to entry,
not over the whole 15 s, so the DSM is a little larger and the steps longer: the applied references
first differ at t = 0.6 s (feedforward, robust) and t = 6.4 s (nominal law), and differ at 132, 113 and
49 of the 151 samples.
Applied references moved by at most 1.7e-2 (feedforward), 3.7e-2 (nominal) and 4.2e-2 (robust);
smallest margins by at most 6.5e-4, 3.0e-4 and 3.2e-3; the paper case settles at 13.155 s (was
13.05 s), its nominal law at 13.335 s (was 13.445 s).  No bisection or MPC decision changed.
Re-recorded for issue 28 again, the same three trajectory-ERG cases, when the certificate's P became
the modal Lyapunov function (``native/certificate.c``, ``coop_modal_lyapunov``) in place of A'P + PA = -I's:
predictions enter their sets sooner, so the DSM (the smallest margin up to entry) covers a shorter
stretch.  The applied references first differ at t = 0.6 s (feedforward, robust) and 6.6 s (nominal
law), at 102, 22 and 75 of the 151 samples, by at most 1.9e-3, 3.4e-3 and 8.2e-4; the smallest margins
moved by at most 6.8e-5, 2.4e-4 and 2.3e-5.  The paper case settles at 13.145 s (was 13.155 s), its
nominal law at 13.330 s (was 13.335 s), the robust case at 8.635 s as before.  No bisection or MPC
decision changed.
Every other case is still the recording from df952f9.

Issue 31 made OSQP the MPC's default again, polished to the QPs' exact optimum: the DAQP recordings
above keep ``qp_solver = "daqp"`` pinned in their overrides and stay as recorded, and the same seven
MPC cases on OSQP (``osqp-...``) were recorded then (``python tests/test_golden.py --write osqp-``),
compared to 1e-5 like the others (OSQP's iterates are not bit-stable across builds; its polished
answers equal the exact optimum to about 1e-7, tests/test_mpc.py).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
FIXTURE = HERE / "data" / "golden_governors.npz"
PAPER = HERE.parent / "experiments" / "paper"
SAMPLE_EVERY = 40
"""Applied references are recorded every 40 fine steps (0.2 s: one governor period at 5 ms)."""

BOX = {"m_a": [0.08, 0.12], "m_b": [0.024, 0.036], "m_s": [0.8, 1.2], "T_max": [0.68, 1.02]}
"""The acceptance box of tests/test_robust.py."""
ROBUST = {
    "nominal_model": {"T_max": 0.85},
    "controller": {"thrust_law": "feedforward"},
    "reference": {"x": 0.5, "alpha": 3 * np.pi / 4},
    "governor": {"kind": "bisection", "period": 0.2, "horizon": 15.0},
    "uncertainty": {"model": BOX},
    "simulation": {"duration": 30.0},
}


DAQP = "governor.mpc.qp_solver='daqp'"
OSQP = "governor.mpc.qp_solver='osqp'"


def _cases() -> dict[str, tuple[str | dict, list[str]]]:
    """name -> (paper file stem, or a robust data table; --set overrides)."""
    out: dict[str, tuple[str | dict, list[str]]] = {}
    for law in ("feedforward", "nominal"):
        for stem in ("rg", "erg_trajectory", "erg_lyapunov", "mpc", "no_rg"):
            out[f"paper-{stem}-{law}"] = (stem, [f"controller.thrust_law='{law}'"])
        # the governor suite's scenarios (tests/test_governors.py::GOVERNED), spelled out so that the
        # fixture does not depend on the registry's variants
        for kind, variant in (("bisection", {}), ("erg", {"dsm": "lyapunov"}), ("erg", {"dsm": "trajectory"}),
                              ("mpc", {"decision": "constant"}),
                              ("mpc", {"decision": "sequence", "linearize_at": "state"})):
            sets = [f"governor.kind='{kind}'"] + [f"governor.{kind}.{k}='{v}'" for k, v in variant.items()]
            sets.append(f"controller.thrust_law='{law}'")
            out["suite-" + "-".join([kind, *variant.values(), law])] = ("rg", sets)
        out[f"suite-bisection-pi4-{law}"] = ("rg", ["reference.alpha=0.7853981633974483", "reference.x=-0.3",
                                                    f"controller.thrust_law='{law}'"])
    for kind in ("bisection", "erg", "mpc"):
        out[f"robust-{kind}"] = (ROBUST, [f"governor.kind='{kind}'"])
    # the MPC cases recorded on DAQP keep it, pinned (OSQP became the default again with issue 31) ...
    for name, (source, sets) in list(out.items()):
        if "mpc" in name:
            out[name] = (source, [*sets, DAQP])
    # ... and the same cases on OSQP, polished to the exact optimum (recorded with issue 31)
    for name, (source, sets) in list(out.items()):
        if "mpc" in name:
            out[f"osqp-{name}"] = (source, [s for s in sets if s != DAQP] + [OSQP])
    # sampled, delayed prediction with measurement noise: the delay line the simulator hands over
    out["sampled-robust-bisection"] = (ROBUST, ["governor.predict_sampled=true", "simulation.duration=6.0",
                                                "disturbances.controller_sample_time=0.005",
                                                "disturbances.actuator_delay=0.005",
                                                "disturbances.noise_states=['alpha']",
                                                "disturbances.noise_std=[0.001]"])
    return out


CASES = _cases()


def _experiment(source: str | dict, sets: list[str]):
    from coopctl.config import apply_overrides, load_experiment, parse_experiment

    if isinstance(source, str):
        return load_experiment(PAPER / f"{source}.toml", sets)
    return parse_experiment(apply_overrides(source, sets))


def _status(update) -> str:
    """An update's status as the code before the redesign wrote it: free text such as
    ``"hold (certification failed)"``, now ``Status.HOLD`` with ``detail = "certification failed"``."""
    detail = getattr(update, "detail", "")
    return f"{update[3]} ({detail})" if detail else str(update[3])


def record(name: str, extra: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """What the fixture keeps of one case (arrays prefixed by the case's name); ``extra``: more --set overrides."""
    from coopctl.simulation import simulate
    from governors import GovernorError

    source, sets = CASES[name]
    sets = [*sets, *extra]
    try:
        traj = simulate(_experiment(source, sets))
    except GovernorError as exc:
        return {f"{name}/error": np.array(str(exc).split(":")[0])}
    decisions = [f"{_status(u)}|{','.join(map(str, u[4]))}|{u[2]}" for u in traj.updates]
    return {
        f"{name}/applied": traj.applied[::SAMPLE_EVERY].copy(),
        f"{name}/min_margins": traj.margins.min(axis=0),
        f"{name}/switch_min": (traj.switch_margins.min(axis=0) if len(traj.switch_margins) else np.zeros(0)),
        f"{name}/decisions": np.array(decisions, dtype=str),
        f"{name}/target": (np.zeros(0) if traj.target is None else np.asarray(traj.target, float)),
    }


@pytest.fixture(scope="module")
def golden():
    with np.load(FIXTURE) as data:
        return {k: data[k] for k in data.files}


@pytest.mark.parametrize("name", sorted(CASES))
def test_golden(golden, name):
    got = record(name)
    want = {k: v for k, v in golden.items() if k.startswith(f"{name}/")}
    assert sorted(got) == sorted(want), "a case that failed before must fail now, and the reverse"
    if f"{name}/error" in want:
        assert str(got[f"{name}/error"]) == str(want[f"{name}/error"])
        return
    got_d, want_d = list(got[f"{name}/decisions"]), list(want[f"{name}/decisions"])
    if _is_bisection(name):
        # the reordered search (governor.bisection.warm_start, the default) takes the same decisions
        # with other rollout counts; test_golden_plain_bisection pins the counts of the plain search,
        # test_reordered_search_costs_less its cost
        assert [d.rsplit("|", 1)[0] for d in got_d] == [d.rsplit("|", 1)[0] for d in want_d]  # status, events
    else:
        assert got_d == want_d  # same status, events, rollouts
    _compare(got, want, name)


def _is_bisection(name: str) -> bool:
    source, sets = CASES[name]
    kind = source["governor"]["kind"] if isinstance(source, dict) else {"rg": "bisection"}.get(source, source)
    for s in sets:
        if s.startswith("governor.kind="):
            kind = s.split("=", 1)[1].strip("'")
    return kind == "bisection"


def _compare(got: dict, want: dict, name: str) -> None:
    tol = 1e-5 if "mpc" in name else 1e-12
    for key in ("applied", "min_margins", "switch_min", "target"):
        np.testing.assert_allclose(got[f"{name}/{key}"], want[f"{name}/{key}"], rtol=0, atol=tol, err_msg=key)


@pytest.mark.parametrize("name", sorted(n for n in CASES if _is_bisection(n)))
def test_golden_plain_bisection(golden, name):
    """With ``warm_start = false`` the bisection RG is the recorded one to the rollout: every update's
    status, events and rollout count, and the trajectories to 1e-12 (early termination of the
    admissibility checks changes no verdict)."""
    got = record(name, ("governor.bisection.warm_start=false",))
    want = {k: v for k, v in golden.items() if k.startswith(f"{name}/")}
    assert sorted(got) == sorted(want)
    if f"{name}/error" in want:
        return
    assert list(got[f"{name}/decisions"]) == list(want[f"{name}/decisions"])
    _compare(got, want, name)


def test_golden_covers_every_case(golden):
    """The fixture holds every case (a case added here must be recorded from the old code)."""
    stored = {k.split("/")[0] for k in golden}
    assert stored == set(CASES)


if __name__ == "__main__" and "--write" in sys.argv:
    # "--write": every case; "--write PREFIX": re-record the cases whose name starts with PREFIX only
    sys.path.insert(0, str(HERE.parent))
    prefix = sys.argv[sys.argv.index("--write") + 1] if sys.argv[-1] != "--write" else ""
    out: dict[str, np.ndarray] = {}
    if prefix:
        with np.load(FIXTURE) as data:
            out = {k: data[k] for k in data.files if not k.startswith(prefix)}
    for case in (c for c in CASES if c.startswith(prefix)):
        out.update(record(case))
        print(case, "error" if f"{case}/error" in out else len(out[f"{case}/decisions"]))
    np.savez_compressed(FIXTURE, **out)
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size} bytes)")


@pytest.mark.parametrize("name", ["paper-rg-feedforward", "robust-bisection"])
def test_reordered_search_costs_less(name, monkeypatch):
    """The default search order costs less than the plain bisection on the recorded cases: fewer
    integrator steps in all (a nominal check's cost is its steps; a robust one's, its scenarios'
    steps), counted by the context, not timed."""
    from coopctl.rollout import Rollout
    from coopctl.simulation import simulate
    from governors.base import GovernorContext

    counted: list[int] = []
    original = GovernorContext.predict_robust

    def counting(self, *args, **kwargs):
        res = original(self, *args, **kwargs)
        counted.append(res.total_steps if hasattr(res, "total_steps") else res.steps)
        return res

    def counting_nominal(self, *args, **kwargs):  # the nominal checks' path, without a result object
        ok = original_nominal(self, *args, **kwargs)
        counted.append(self.last_steps)
        return ok

    original_nominal = Rollout.admissible
    monkeypatch.setattr(GovernorContext, "predict_robust", counting)
    monkeypatch.setattr(Rollout, "admissible", counting_nominal)
    # the checks counted one by one: with predict_robust replaced the search calls each check back
    # (the same search as the one compiled call: tests/test_governors.py::test_the_one_search_is_its_python_oracle)
    steps = {}
    source, sets = CASES[name]
    for warm in (True, False):
        counted.clear()
        simulate(_experiment(source, [*sets, f"governor.bisection.warm_start={str(warm).lower()}"]))
        steps[warm] = sum(counted)
    assert steps[True] < steps[False], steps
