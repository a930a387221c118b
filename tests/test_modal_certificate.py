"""The certificate's modal Lyapunov function (issue 28; ``native/modal.c``, ``native/certificate.c``).

``modal.c`` decomposes the certificate's 6 x 6 linearization (shifted QR, inverse iteration); it is
checked against numpy here on random matrices.  The certificate's P is then checked with this test's own
arithmetic (numpy, the library's Linearizer and the kernel's branch margins): P > 0, A'P + PA < 0,
every margin keeps at least 1 - 1/1.1 of its equilibrium value on the ellipsoid to first order, the
ellipsoid lies in the plant's certificate box, and the linearized flow stays in it.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from coopctl.config import load_experiment
from coopctl.kernel import branch_margins_function
from coopctl.native import library
from coopctl.plants.rod.closed_loop import CERTIFICATE_BOX
from coopctl.rollout import Linearizer
from coopctl.simulation import build_governor

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"
BOX = np.array(CERTIFICATE_BOX)
N = 6


def _lib():
    lib = library(test_build=True)
    if lib is None or lib.modal_decompose is None:
        pytest.skip("no C compiler: the certificate is the compiled library's")
    return lib


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data_as(ctypes.c_void_p)


def _decompose(A: np.ndarray, scale: np.ndarray):
    lib = _lib()
    n = A.shape[0]
    A = np.ascontiguousarray(A, dtype=float)
    scale = np.ascontiguousarray(scale, dtype=float)
    lam, V, W = np.zeros(2 * n), np.zeros(2 * n * n), np.zeros(2 * n * n)
    ok = lib.modal_decompose(_ptr(A), n, _ptr(scale), _ptr(lam), _ptr(V), _ptr(W))
    as_complex = lambda a: a[0::2] + 1j * a[1::2]  # noqa: E731
    return bool(ok), as_complex(lam), as_complex(V).reshape(n, n), as_complex(W).reshape(n, n)


@st.composite
def matrices(draw):
    """Real n x n matrices V diag(lam) V^-1 with distinct eigenvalues spread over five decades (the rod's:
    -2859 to -0.019 1/s), some in conjugate pairs, and a random well-conditioned basis."""
    n = draw(st.integers(2, 8))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    blocks, k = [], 0
    while k < n:
        rate = -10.0 ** rng.uniform(-2.0, 3.5)
        if k + 1 < n and rng.uniform() < 0.5:
            w = abs(rate) * rng.uniform(0.1, 10.0)
            blocks.append(np.array([[rate, w], [-w, rate]]))
            k += 2
        else:
            blocks.append(np.array([[rate]]))
            k += 1
    D = scipy.linalg.block_diag(*blocks)
    T = rng.normal(size=(n, n)) + 3.0 * np.eye(n)
    return T @ D @ np.linalg.inv(T), 10.0 ** rng.uniform(-1.0, 1.5, n)


@settings(max_examples=60, deadline=None)
@given(case=matrices())
def test_the_decomposition_is_numpys(case):
    A, scale = case
    ok, lam, V, W = _decompose(A, scale)
    assert ok
    ref = np.linalg.eigvals(A)
    size = np.abs(ref).max()
    assert np.abs(np.sort_complex(lam) - np.sort_complex(ref)).max() <= 1e-7 * size
    # its own identities, in numpy's arithmetic: A V = V diag(lam), V W = I, unit columns in x / scale
    assert np.abs(A @ V - V * lam).max() <= 1e-8 * np.abs(A).max() * np.abs(V).max()
    assert np.abs(V @ W - np.eye(len(A))).max() <= 1e-8
    np.testing.assert_allclose(np.linalg.norm(V / scale[:, None], axis=0), 1.0, rtol=1e-12)
    # conjugate pairs exactly, real eigenvalues with real vectors
    for k in range(len(A)):
        if lam[k].imag == 0.0:
            assert np.all(V[:, k].imag == 0.0)
        else:
            j = int(np.argmin(np.abs(lam - np.conj(lam[k]))))
            assert lam[j] == np.conj(lam[k]) and np.array_equal(V[:, j], np.conj(V[:, k]))


@pytest.mark.parametrize("A", [
    # a complex pair 1e-8 off the real axis, and two real eigenvalues 1e-8 apart (sqrt(tr^2/4 - det) lost both)
    np.array([[-1.0, 1e-8], [-1e-8, -1.0]]),
    np.array([[1.0, 2.0], [3.0, 4.0]]) @ np.diag([-1.0, -1.0 - 1e-8]) @ np.linalg.inv([[1.0, 2.0], [3.0, 4.0]]),
    # a real eigenvalue of -0.0126 beside a stiff pair -1212 +- 7220i: the complex QR leaves 5.5e-12 of
    # imaginary noise on it, which must not make it complex (found by review; the generator's own draw)
    np.array([[488.4949912547787, -3717.2348410961613, 1975.022795909666],
              [3391.393373925372, -6280.916680340354, 7223.084632149639],
              [276.70782258108983, -8876.896344816225, 3368.7910791761346]]),
], ids=["pair_1e-8_off_the_axis", "reals_1e-8_apart", "small_real_beside_a_stiff_pair"])
def test_near_degenerate_but_well_conditioned_matrices_decompose(A):
    ok, lam, V, W = _decompose(A, np.ones(len(A)))
    assert ok
    assert np.abs(np.sort_complex(lam) - np.sort_complex(np.linalg.eigvals(A))).max() <= 1e-7 * np.abs(A).max()
    assert np.abs(A @ V - V * lam).max() <= 1e-8 * np.abs(A).max() * np.abs(V).max()
    assert np.abs(V @ W - np.eye(len(A))).max() <= 1e-8


@pytest.mark.parametrize("A", [
    np.array([[-1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.0, 0.0, -1.0]]),  # a Jordan block: one eigenvector
    -np.eye(3),                                                          # repeated: inverse iteration gives one
], ids=["jordan", "repeated"])
def test_defective_or_repeated_eigenvalues_are_refused(A):
    """Where there is no basis of distinct eigenvectors the decomposition says so (the certificate then
    solves A'P + PA = -I instead)."""
    assert not _decompose(A, np.ones(3))[0]


def _references():
    """(experiment, state, reference) triples across the governors' cases: rg.toml (both laws), case A and
    the I_b = 40, zeta_alpha = 0 scenario of case C, at steps of 1/32 to 1/2 of the way from the paper's
    start and back from near the target."""
    out = []
    for path, sets in (("paper/rg.toml", ()), ("paper/rg.toml", ("controller.thrust_law='nominal'",)),
                       ("sound/case_a.toml", ()), ("sound/case_a.toml", ("model.I_b=40.0", "model.zeta_alpha=0.0"))):
        exp = load_experiment(EXPERIMENTS / path, list(sets))
        gov = build_governor(exp)
        s0 = exp.initial.vector()
        v0 = gov.context.plant.reference_of(s0)
        target = gov.target(exp.reference.vector())
        for c in (1 / 32, 1 / 8, 1 / 4, 1 / 2, 0.9):
            out.append((exp, gov.context, s0, v0 + c * (target - v0)))
    return out


@pytest.mark.parametrize("identity_q", [False, True], ids=["modal", "fallback"])
def test_the_certificate_is_an_invariant_admissible_ellipsoid_to_first_order(identity_q):
    """Both P's: the modal one, and the fallback's A'P + PA = -I (forced by the test build's flag; then
    also A'P + PA = -I to 1e-9 by this test's arithmetic)."""
    lib = _lib()
    branch = branch_margins_function()
    certified = modal = 0
    for _exp, ctx, s0, v in _references():
        r = ctx.rollout
        out = np.zeros(3 + 7 + N * N)
        lib.cert_describe(_ptr(np.ascontiguousarray(s0)), _ptr(np.ascontiguousarray(v)), _ptr(r.pm), _ptr(r.pc),
                          _ptr(r.pk), int(identity_q), _ptr(out))
        if out[0] != 1:
            continue  # not certifiable here (the nominal law's unstable equilibria near pi/2)
        certified += 1
        modal += out[1] == 1
        c_star, xbar, P = out[2], out[3:10], out[10:].reshape(N, N)
        A, _, _, g, Gs, _ = Linearizer(r.pm, r.pc, r.pk, kernel=ctx.kernel)(xbar, v)
        A = A[:N, :N]
        h, H = branch(xbar, v, r.pm, r.pc)
        g_all = np.r_[g, np.array(h).ravel()]
        G_all = np.r_[Gs[:, :N], np.array(H)[:, :N]]
        active = np.r_[g < 500.0, np.ones(len(g_all) - len(g), bool)]  # disabled margins read 1e3
        assert np.allclose(P, P.T, rtol=0, atol=1e-12 * np.abs(P).max())
        assert np.linalg.eigvalsh(P).min() > 0
        assert np.linalg.eigvalsh(A.T @ P + P @ A).max() < 0
        if identity_q:
            assert np.abs(A.T @ P + P @ A + np.eye(N)).max() <= 1e-9 * np.abs(A).max() * np.abs(P).max()
        Pinv = np.linalg.inv(P)
        drop = np.sqrt(c_star * np.einsum("ij,jk,ik->i", G_all, Pinv, G_all))
        assert np.all((g_all - drop)[active] >= (1 - 1 / 1.1) * g_all[active] - 1e-9)
        assert np.all(np.sqrt(c_star * np.diag(Pinv)) <= BOX * (1 + 1e-9))
        # invariance of the linearized flow from points of its boundary, over 200 s
        rng = np.random.default_rng(0)
        L = np.linalg.cholesky(P)
        for _ in range(20):
            u = rng.normal(size=N)
            e = np.linalg.solve(L.T, u / np.linalg.norm(u)) * math.sqrt(c_star)
            for t in (0.1, 1.0, 10.0, 50.0, 200.0):
                f = scipy.linalg.expm(A * t) @ e
                assert f @ P @ f <= c_star * (1 + 1e-9)
    # not vacuous, and the P asked for is the one set up (no fallback to A'P + PA = -I on these loops)
    assert certified >= 15 and modal == (0 if identity_q else certified), (certified, modal)


def test_no_certificate_falls_back_over_the_early_termination_pairs(paper_dir):
    """The modal P is the one the rollouts set up: over 300 (state, reference) pairs of the early-termination
    tests' distribution (``tests/test_early_termination.py``), none fell back to A'P + PA = -I (the test
    build's counter), and the predictions did enter certified sets."""
    from test_early_termination import HORIZON_STEPS, _pairs

    lib = _lib()
    lib.cert_cache_clear()
    lib.cert_fallbacks()
    entered = 0
    for rollout, s, v in _pairs(paper_dir, 300, seed=12):
        rollout._native = lib
        entered += rollout.run(s, v, HORIZON_STEPS, stop_on_violation=True, certify=True).admissible
    assert entered > 100, entered
    assert lib.cert_fallbacks() == 0
