"""The native layer: the rollout driver in C, compiled once per machine with the generated step.

The C driver (package data: the files of :data:`DRIVER_FILES`, one job
each) loops over the CasADi-generated functions of :mod:`coopctl.kernel`:
whole rollouts with the terminal condition's certificate, scenario
ensembles (optionally on threads), sampled-data rollouts, batches of
margins and rest points, the linearization, the ERG update and the
bisection search.  The shared library is compiled once and cached under
``$COOPCTL_CACHE`` or the user cache folder (``platformdirs``), named by a
hash of its source, the CasADi version and the flags; parameters are
inputs, so new parameter values never recompile.  Without a C compiler, or
with ``COOPCTL_BACKEND=casadi``, :func:`library` returns ``None`` and
:mod:`coopctl.rollout` runs the same functions on CasADi's virtual machine.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import casadi as ca
import platformdirs

from ..kernel import CERT_FIRST_STEPS, SUBSTEPS, PlantKernel, rod_kernel
from ..spec import ConfigError
from .vm import VMKernels

__all__ = ["ALGORITHM_FILES", "BACKENDS", "CHECK_FN", "DRIVER_FILES", "SHARED_FILES", "Algorithms", "Library",
           "algorithms", "kernels", "cache_dir", "check_backend", "compiled_backend",
           "generated_source", "library", "warm_up"]


_CFLAGS = ("-O2", "-ffp-contract=off", "-fno-semantic-interposition", "-fPIC", "-shared", "-pthread")
"""``-fno-semantic-interposition``: CasADi's helpers (casadi_sq, casadi_fabs, ...) are exported symbols,
which -fPIC alone calls through the PLT rather than inlining (37 such calls a step); the arithmetic is
unchanged.  ``-ffp-contract=off``: no fused multiply-adds, so every product and sum rounds as CasADi's
virtual machine and the C export round them (GCC fuses by default where the target has FMA, as on
aarch64; on x86-64 without ``-march`` it has none, and the flag changes nothing there)."""

_TEST_CFLAGS = (*_CFLAGS, "-DCOOP_TEST_BUILD")
"""The test build's (``library(test_build=True)``): ``COOP_TEST_BUILD`` adds the tests' instrumentation
(``certificate.c``): ``coop_rollout``'s flag bits 2 and 3, ``coop_cert_shrinks``, ``coop_cert_cache_clear``."""


ALGORITHM_FILES = ("navigation.c", "erg.c", "search.c", "trajectory.c", "entry.c")
"""The files of the governors' algorithms, which use nothing of the plant: with the CasADi backend
(``COOPCTL_BACKEND=casadi``: predictions on CasADi's VM) they are compiled alone into
:func:`algorithms`, and the governors run the same search and updates over the VM's checks."""


def cache_dir() -> Path:
    """Where compiled libraries are kept: ``$COOPCTL_CACHE``, else the user cache folder of ``platformdirs``."""
    root = os.environ.get("COOPCTL_CACHE") or platformdirs.user_cache_dir("coopctl", appauthor=False)
    path = Path(root)
    path.mkdir(parents=True, exist_ok=True)
    return path


DRIVER_FILES = ("step.c", "modal.c", "certificate.c", "rollout.c", "ensemble.c", "batch.c", "navigation.c", "erg.c",
                "search.c", "trajectory.c", "entry.c", "library.c")
"""The C driver's files, in the order :func:`generated_source` joins them: the dependency order.  They
become one translation unit after the generated code, so a file uses what the files before it define
(``static`` functions included) and none compiles alone: ``step.c`` the step helpers and the FSAL
advance, ``modal.c`` a small real matrix's eigen-decomposition (the certificate's modal Lyapunov function),
``certificate.c`` the early termination's certificate (Newton, the modal Lyapunov function, the checks,
the caller-owned cache), ``rollout.c`` ``coop_rollout_in``, ``ensemble.c`` ensembles, threads and
sampled rollouts, ``batch.c`` margins, rest points and linearization in batches, ``navigation.c`` the
ERG's navigation field and step clip with Python's hypot, ``erg.c`` the Lyapunov ERG's update,
``search.c`` the bisection RG's update over any check (``coop_bisection_update``), ``trajectory.c`` the
trajectory ERG's update over any check, ``entry.c`` their entry points for a Python check,
``library.c`` the library's entry points ``coop_rollout`` and ``coop_bisection`` (the search over the
compiled rollout) with a certificate cache per thread (and the test build's counters).
:data:`SHARED_FILES` are also the C export's, the same text; :data:`ALGORITHM_FILES` need no plant."""

SHARED_FILES = ("step.c", "modal.c", "certificate.c", "rollout.c", "search.c", "navigation.c", "trajectory.c")
"""The files the C export copies (:mod:`coopctl.export`), in this order: no mutable static state, C99,
``-Wall -Wextra -Werror`` clean."""


def generated_source(kernel: PlantKernel | None = None) -> str:
    """The C source of the native layer for a plant's kernel (default :func:`coopctl.kernel.rod_kernel`):
    CasADi's code for its functions, the size macros, and the files of :data:`DRIVER_FILES` in their order."""
    kernel = kernel or rod_kernel()
    funs = kernel.functions
    return casadi_source(funs) + "\n" + size_defines(funs, kernel) + driver_source(DRIVER_FILES)


def casadi_source(funs) -> str:
    """CasADi's C for the functions ``funs`` (one code generator, in that order), min and max inlined."""
    cg = ca.CodeGenerator("coop_step.c", {"with_header": False, "casadi_real": "double"})
    for f in funs:
        cg.add(f)
    with tempfile.TemporaryDirectory() as tmp:
        # a prefix, not a chdir: the working directory is process-wide state
        source = Path(cg.generate(tmp + os.sep)).read_text()
    return _inline_min_max(source)


def driver_source(names: tuple[str, ...]) -> str:
    """The driver files ``names`` joined in that order (package data of this folder)."""
    package = resources.files(__package__)
    return "\n".join(package.joinpath(name).read_text() for name in names)


def size_defines(funs=None, kernel: PlantKernel | None = None) -> str:
    """The ``COOP_*`` size macros the driver files use, for the functions ``funs`` of ``kernel`` (default
    :func:`coopctl.kernel.rod_kernel` and its functions).

    Sizes from the kernel's plant (``COOP_NS``, ``COOP_NREF``, ``COOP_NPM``, ...); the certificate's box
    ``COOP_CERT_BOX_INIT`` from its hint (:attr:`coopctl.plants.Plant.certificate_box`); ``COOP_CERTIFIES``
    0 for a plant without a certificate (its placeholder box of zeros is then never read: the rollout
    never sets a certificate up); ``COOP_LAW_FF(pc)`` the rod's thrust-law switch (0 for other plants,
    whose two step functions are one); ``COOP_NO_INTEGRAL(pc)`` whether the loop has no integral state.
    """
    kernel = kernel or rod_kernel()
    funs = kernel.functions if funs is None else funs
    (fun, ctrl, pstep, lin, rest, marg, fsal, first, rhs, fsal_nominal, guess, branch, branch_h,
     pre, pre_nominal) = funs
    if kernel.certifies:
        box = kernel.certificate_box
        cert = (f"#define COOP_CERTIFIES 1\n#define COOP_CERT_BOX_INIT {{{', '.join(repr(float(b)) for b in box)}}}\n"
                f"#define COOP_NO_INTEGRAL(pc) ((pc)[{kernel.integral_index}] == 0.0)\n")
    else:
        cert = ("#define COOP_CERTIFIES 0\n#define COOP_CERT_BOX_INIT {0.0, 0.0, 0.0, 0.0, 0.0, 0.0}\n"
                "#define COOP_NO_INTEGRAL(pc) ((void)(pc), 0)\n")
    law = (f"#define COOP_LAW_FF(pc) ((pc)[{kernel.law_index}] > 0.5)\n" if kernel.law_index is not None
           else "#define COOP_LAW_FF(pc) ((void)(pc), 0)\n")
    sub = SUBSTEPS if kernel.integrator == "etd2rk" else 1
    sz_arg, sz_res, sz_iw, sz_w = fun.sz_arg(), fun.sz_res(), fun.sz_iw(), fun.sz_w()
    others = funs[1:]
    return (f"#define COOP_NS {kernel.n_state}\n#define COOP_NG {kernel.n_constraints}\n"
            f"#define COOP_NREF {kernel.n_ref}\n" + cert + law +
            f"#define COOP_NPM {kernel.n_pm}\n#define COOP_NPK {kernel.n_pk}\n#define COOP_NPC {kernel.n_pc}\n"
            f"#define COOP_SZ_W_BD {max(guess.sz_w(), 1)}\n#define COOP_SZ_IW_BD {guess.sz_iw()}\n"
            f"#define COOP_NH {branch.size1_out(0)}\n"
            f"#define COOP_SZ_W_BR {max(branch.sz_w(), branch_h.sz_w(), 1)}\n"
            f"#define COOP_SZ_IW_BR {max(branch.sz_iw(), branch_h.sz_iw())}\n"
            f"#define COOP_SZ_ARG {sz_arg}\n#define COOP_SZ_RES {sz_res}\n"
            f"#define COOP_SZ_IW {sz_iw}\n#define COOP_SZ_W {max(sz_w, 1)}\n"
            f"#define COOP_SUB {sub}\n#define COOP_CERT_FIRST {CERT_FIRST_STEPS}\n"
            f"#define COOP_SZ_W2 {max(ctrl.sz_w(), 1)}\n#define COOP_SZ_IW2 {ctrl.sz_iw()}\n"
            f"#define COOP_SZ_W3 {max(pstep.sz_w(), 1)}\n#define COOP_SZ_IW3 {pstep.sz_iw()}\n"
            f"#define COOP_SZ_W4 {max(lin.sz_w(), 1)}\n#define COOP_SZ_IW4 {lin.sz_iw()}\n"
            f"#define COOP_SZ_W5 {max(rest.sz_w(), 1)}\n#define COOP_SZ_IW5 {rest.sz_iw()}\n"
            f"#define COOP_SZ_W6 {max(marg.sz_w(), 1)}\n#define COOP_SZ_IW6 {marg.sz_iw()}\n"
            f"#define COOP_SZ_W7 {max(fsal.sz_w(), fsal_nominal.sz_w(), 1)}\n"
            f"#define COOP_SZ_IW7 {max(fsal.sz_iw(), fsal_nominal.sz_iw())}\n"
            f"#define COOP_NQ {max(pre.size1_out(0), pre_nominal.size1_out(0), 1)}\n"
            f"#define COOP_SZ_W_PRE {max(pre.sz_w(), pre_nominal.sz_w(), 1)}\n"
            f"#define COOP_SZ_IW_PRE {max(pre.sz_iw(), pre_nominal.sz_iw())}\n"
            f"#define COOP_SZ_W8 {max(first.sz_w(), 1)}\n#define COOP_SZ_IW8 {first.sz_iw()}\n"
            f"#define COOP_SZ_W_RHS {max(rhs.sz_w(), 1)}\n#define COOP_SZ_IW_RHS {rhs.sz_iw()}\n"
            f"#define COOP_SZ_ARG_MAX {max(*(f.sz_arg() for f in others), 8)}\n"
            f"#define COOP_SZ_RES_MAX {max(*(f.sz_res() for f in others), 8)}\n")


def cert_cache_bound(kernel: PlantKernel | None = None) -> int:
    """Doubles that certainly hold certificate.c's ``coop_cert_cache`` (outside the test build): every
    ``int`` counted as a double, so padding cannot exceed it (the C export's state holds it; its
    source checks the bound at compile time)."""
    k = kernel or rod_kernel()
    n_t = k.n_constraints + k.functions[11].size1_out(0)   # COOP_NT: the margins and branch margins
    cert = 5 + n_t + k.n_state + 36 + 1 + 36 + n_t + n_t + 6 * n_t + 6 + 2
    entry = (3 + k.n_pm + k.n_pc + k.n_pk) + 1 + cert
    return 8 * entry + 2


def _inline_min_max(source: str) -> str:
    """CasADi's ``casadi_fmin``/``casadi_fmax`` as comparisons instead of libm's ``fmin``/``fmax``.

    A step makes about two dozen of them (the saturations); as libm calls they cannot be inlined,
    and a step took about 10 % longer.  The two agree on every pair of numbers (libm's can differ
    in the sign of a zero result); with a NaN the comparison returns the second argument, libm the
    number, so a NaN in a bound propagates (the driver counts a NaN margin as a violation).  If
    CasADi's helper text changes, nothing is replaced and only speed is lost.
    """
    return (source.replace("  return fmin(x, y);", "  return x<y ? x : y;")
            .replace("  return fmax(x, y);", "  return x>y ? x : y;"))


def _compile(source: str, cflags: tuple[str, ...] = _CFLAGS,
             what: str = "the rollout, using CasADi's VM") -> Path | None:
    digest = hashlib.sha256((source + ca.__version__ + " ".join(cflags)).encode()).hexdigest()[:16]
    target = cache_dir() / f"coop_step_{digest}.so"
    if target.exists():
        return target
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp, "coop_step.c")
        src.write_text(source)
        out = Path(tmp, target.name)
        cmd = [cc, *cflags, "-o", str(out), str(src), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            warnings.warn(f"compiling {what} failed: {proc.stderr[:500]}",
                          RuntimeWarning, stacklevel=3)
            return None
        # atomic publish, so that parallel processes never load a half-written file
        tmp_target = target.with_suffix(f".{os.getpid()}.tmp")
        shutil.copyfile(out, tmp_target)
        os.replace(tmp_target, target)
    return target


@dataclass
class Library:
    """The loaded shared library and its typed entry points."""

    compiled = True
    """The compiled library (:class:`coopctl.native.vm.VMKernels` has the same entry points on CasADi's VM)."""

    lib: ctypes.CDLL
    kernel: PlantKernel
    """The plant kernel the library is generated from (its sizes: :attr:`PlantKernel.n_state`, ...)."""
    fn: object
    sampled: object
    linearize: object
    rest: object
    ensemble_sampled: object
    margins: object
    ensemble_mt: object
    rhs: object
    lyapunov: object
    bisection: object
    """The bisection RG's update over the compiled rollout (``coop_bisection``, library.c)."""
    trajectory: object
    """The trajectory ERG's update over the compiled rollout (``coop_trajectory``, library.c)."""
    algorithms: Algorithms
    cert_cache_clear: object | None
    """Empties the calling thread's cache of early-termination certificates; returns its hit count
    (the test build's only, else ``None``)."""
    cert_shrinks: object | None
    """The levels the calling thread's certificate checks halved since the last call (the test
    build's only, else ``None``)."""
    cert_fallbacks: object | None = None
    """The certificates the calling thread set up with ``A'P + PA = -I`` because the modal Lyapunov
    function failed, since the last call (the test build's only, else ``None``)."""
    modal_decompose: object | None = None
    """``(A, n, scale, lam, V, W) -> int``: ``modal.c``'s eigen-decomposition (the test build of a plant
    with a certificate only, else ``None``)."""
    cert_describe: object | None = None
    """``(s, v, pm, pc, pk, identity_q, out)``: the certificate of v set up whole (``identity_q``: with
    ``A'P + PA = -I``, the fallback), its status, modal flag, c*, xbar and P written to ``out``
    (``library.c``; the test build of a plant with a certificate only, else ``None``)."""


BACKENDS = ("auto", "native", "casadi")
"""Values of ``COOPCTL_BACKEND`` (unset or empty means ``auto``): ``auto`` the compiled library where a C
compiler builds it, else CasADi's VM; ``native`` the compiled library or an error; ``casadi`` the
predictions on CasADi's VM (the governors' algorithms still compiled, :func:`algorithms`)."""


def check_backend() -> str:
    """The backend ``COOPCTL_BACKEND`` asks for; an unknown value is a :class:`ConfigError`
    (a typo must not silently pick the other backend)."""
    value = os.environ.get("COOPCTL_BACKEND", "").strip().lower() or "auto"
    if value not in BACKENDS:
        raise ConfigError(f"COOPCTL_BACKEND = {os.environ['COOPCTL_BACKEND']!r}: allowed "
                          f"{', '.join(BACKENDS)} (or unset)")
    return value


def library(test_build: bool = False, kernel: PlantKernel | None = None) -> Library | None:
    """The compiled library, built once (``None`` without a C compiler or with ``COOPCTL_BACKEND=casadi``).

    ``test_build``: the tests' build, a second library compiled with ``COOP_TEST_BUILD`` (see
    ``certificate.c``): its ``coop_rollout`` takes the flag bits 2 and 3 (ignored by the other), and
    ``cert_cache_clear`` and ``cert_shrinks`` are not ``None``.  The same numbers otherwise.
    ``kernel``: the plant kernel to generate it from (:func:`coopctl.kernel.plant_kernel`), default the
    rod's; one library per kernel, compiled once (cached by its source)."""
    return _library(bool(test_build), kernel or rod_kernel())


@functools.lru_cache(maxsize=16)
def _library(test_build: bool, kernel: PlantKernel) -> Library | None:
    backend = check_backend()
    if backend == "casadi":
        if kernel is not rod_kernel():
            raise ConfigError(f"COOPCTL_BACKEND = 'casadi': plant {kernel.plant!r} runs compiled only (the CasADi-VM "
                              "backend is the rod's); unset it")
        return None
    path = _compile(generated_source(kernel), _TEST_CFLAGS if test_build else _CFLAGS)
    if path is None:
        if kernel is not rod_kernel():
            raise ConfigError(f"plant {kernel.plant!r}: its compiled library could not be built (no C compiler found "
                              "as $CC, cc, gcc or clang, or it failed: see the warning); it runs compiled only")
        if backend == "native":  # asked for the compiled library: never the VM in its place
            raise ConfigError("COOPCTL_BACKEND = 'native': the compiled library could not be built (no C compiler "
                              "found as $CC, cc, gcc or clang, or it failed: see the warning); unset it for the VM")
        return None
    lib = ctypes.CDLL(str(path))
    fn = lib.coop_rollout
    # pointers pass as integer addresses (a.ctypes.data): data_as() costs microseconds a call
    dp = ctypes.c_void_p
    fn.argtypes = [dp, dp, dp, dp, dp, ctypes.c_double, ctypes.c_int, dp, dp, dp, dp, ctypes.c_int]
    fn.restype = ctypes.c_int
    sampled = lib.coop_sampled_rollout
    ip = ctypes.c_void_p
    sampled.argtypes = [dp, dp, dp, dp, dp, ctypes.c_double, ctypes.c_int, ctypes.c_int, dp, ctypes.c_int, dp,
                        ctypes.POINTER(ctypes.c_int), dp, dp, dp, dp]
    sampled.restype = ctypes.c_int
    lin = lib.coop_linearize
    lin.argtypes = [dp] * 11
    lin.restype = ctypes.c_int
    ens_mt = lib.coop_ensemble_mt
    ens_mt.argtypes = [dp, dp, dp, dp, dp, ip, ctypes.c_int, ctypes.c_double, ctypes.c_int, dp, ip, dp, ctypes.c_int,
                       ctypes.c_int]
    ens_mt.restype = ctypes.c_int
    ens_s = lib.coop_ensemble_sampled
    ens_s.argtypes = [dp, dp, dp, dp, dp, ip, ctypes.c_int, ctypes.c_double, ctypes.c_int, ctypes.c_int, dp,
                      ctypes.c_int, ctypes.c_int, ctypes.c_double, ctypes.c_int, dp, ip, dp, ctypes.c_int]
    ens_s.restype = ctypes.c_int
    marg = lib.coop_margins_batch
    marg.argtypes = [ctypes.c_int] + [dp] * 6
    marg.restype = None
    rest = lib.coop_rest_batch
    rest.argtypes = [ctypes.c_int] + [dp] * 11
    rest.restype = None
    rhs = lib.coop_reference_rhs
    rhs.argtypes = [dp] * 6
    rhs.restype = ctypes.c_int
    bis = lib.coop_bisection
    bis.argtypes = [dp] * 6 + [ctypes.c_double, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                               ctypes.c_double, ctypes.c_double, ip, dp, ip]
    bis.restype = ctypes.c_int
    traj = lib.coop_trajectory
    traj.argtypes = [dp] * 6 + [ctypes.c_double, ctypes.c_int, ctypes.c_int, dp, ctypes.c_double, ctypes.c_double,
                                dp]
    traj.restype = ctypes.c_int
    clear = shrinks = fallbacks = modal = describe = None
    if test_build:
        clear = lib.coop_cert_cache_clear
        clear.argtypes = []
        clear.restype = ctypes.c_long
        shrinks = lib.coop_cert_shrinks
        shrinks.argtypes = []
        shrinks.restype = ctypes.c_long
        fallbacks = lib.coop_cert_fallbacks
        fallbacks.argtypes = []
        fallbacks.restype = ctypes.c_long
        if hasattr(lib, "coop_modal_decompose"):
            modal = lib.coop_modal_decompose
            modal.argtypes = [dp, ctypes.c_int, dp, dp, dp, dp]
            modal.restype = ctypes.c_int
            describe = lib.coop_cert_describe
            describe.argtypes = [dp] * 5 + [ctypes.c_int, dp]
            describe.restype = None
    algo = _algorithm_entries(lib)
    return Library(lib=lib, kernel=kernel, fn=fn, sampled=sampled, linearize=lin, rest=rest,
                   ensemble_sampled=ens_s, margins=marg, ensemble_mt=ens_mt, rhs=rhs, lyapunov=algo.lyapunov,
                   bisection=bis, trajectory=traj, algorithms=algo, cert_cache_clear=clear, cert_shrinks=shrinks,
                   cert_fallbacks=fallbacks, modal_decompose=modal, cert_describe=describe)


CHECK_FN = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double),
                            ctypes.POINTER(ctypes.c_int))
"""The C type of a check written in Python (``coop_py_check_fn`` of ``entry.c``): ``(key, cand, min_margin,
verdict) -> None``, writing 1 (admissible) or 0 into ``verdict[0]``; a verdict not written (preset to -1)
aborts the update."""


@dataclass
class Algorithms:
    """The governors' algorithms (:data:`ALGORITHM_FILES`) as typed entry points: from the library, or
    compiled alone (:func:`algorithms`)."""

    lib: ctypes.CDLL
    bisection: object
    """``coop_bisection_cb``: the bisection RG's update over a :data:`CHECK_FN`."""
    trajectory: object
    """``coop_trajectory_cb``: the trajectory ERG's update over a :data:`CHECK_FN`."""
    lyapunov: object
    """``coop_lyapunov_update``: the Lyapunov ERG's update."""
    lyapunov_affine: object
    """``coop_lyapunov_affine_update``: the Lyapunov ERG's update of a linear loop."""
    navigation: object
    """``coop_navigation_at``: the navigation field rho(target, v)."""
    clip_step: object
    """``coop_clip_step_at(m, v, step, target, cand)``: the clipped candidate of m references."""
    py_hypot: object
    """``coop_py_hypot_at``: Python's ``math.hypot`` as the navigation field computes it."""


def _algorithm_entries(lib: ctypes.CDLL) -> Algorithms:
    dp, ip = ctypes.c_void_p, ctypes.c_void_p
    bis = lib.coop_bisection_cb
    bis.argtypes = [CHECK_FN, dp, ctypes.c_int, dp, dp, ctypes.c_int, ctypes.c_int, ctypes.c_double,
                    ctypes.c_double, ip, ctypes.c_double, dp, ip]
    bis.restype = ctypes.c_int
    traj = lib.coop_trajectory_cb
    traj.argtypes = [CHECK_FN, dp, dp, dp, dp, ctypes.c_double, ctypes.c_double, dp]
    traj.restype = ctypes.c_int
    lyap = lib.coop_lyapunov_update
    lyap.argtypes = [ctypes.c_int, ctypes.c_int] + [dp] * 7
    lyap.restype = ctypes.c_int
    lyap_affine = lib.coop_lyapunov_affine_update
    lyap_affine.argtypes = [ctypes.c_int] * 3 + [dp] * 9
    lyap_affine.restype = ctypes.c_int
    nav = lib.coop_navigation_at
    nav.argtypes = [dp] * 4
    nav.restype = None
    clip = lib.coop_clip_step_at
    clip.argtypes = [ctypes.c_int] + [dp] * 4
    clip.restype = None
    hyp = lib.coop_py_hypot_at
    hyp.argtypes = [ctypes.c_double, ctypes.c_double]
    hyp.restype = ctypes.c_double
    return Algorithms(lib=lib, bisection=bis, trajectory=traj, lyapunov=lyap, lyapunov_affine=lyap_affine,
                      navigation=nav, clip_step=clip, py_hypot=hyp)


def algorithms() -> Algorithms | None:
    """The governors' algorithms compiled: the library's (:func:`library`), else, with the CasADi backend,
    :data:`ALGORITHM_FILES` compiled alone (they need no plant); ``None`` without a C compiler."""
    lib = library()
    return lib.algorithms if lib is not None else _algorithms_alone()


@functools.lru_cache(maxsize=1)
def _algorithms_alone() -> Algorithms | None:
    source = "#include <math.h>\n#include <float.h>\n#include <stddef.h>\n" + driver_source(ALGORITHM_FILES)
    path = _compile(source, _CFLAGS, "the governors' algorithms (without them the governors refuse to run)")
    return None if path is None else _algorithm_entries(ctypes.CDLL(str(path)))


def kernels(kernel: PlantKernel | None = None) -> Library | VMKernels:
    """The rollouts' backend for a plant kernel (default the rod's), chosen once: the compiled library
    (:func:`library`), else CasADi's VM (:class:`coopctl.native.vm.VMKernels`, the same entry points; the
    rod's only: another plant without its library is a :class:`ConfigError` of :func:`library`)."""
    lib = library(kernel=kernel)
    return lib if lib is not None else _vm_kernels()


@functools.lru_cache(maxsize=1)
def _vm_kernels() -> VMKernels:
    return VMKernels()


def compiled_backend() -> str:
    """``"native"`` when the compiled C rollout is in use, else ``"casadi"``."""
    return "native" if library() is not None else "casadi"


def warm_up() -> float:
    """Build (or load from cache) the compiled rollout; return the seconds it took."""
    t0 = time.perf_counter()
    library()
    return time.perf_counter() - t0

