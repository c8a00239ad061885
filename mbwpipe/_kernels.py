"""Compiled inner loops of the multivariable Bouc-Wen model.

The model (paper Eq. 4) is integrated in the *input* domain, not in time.
Between two samples the command moves on a straight line
``U(s) = U[q-1] + s * dU``, ``s`` in [0, 1], and the state obeys

    dh/ds = A dU - B (|dU| o h^) - Gamma (dU o |h^|)                (Eq. 4)

which no longer contains time: the result depends on the voltage path only,
whatever the sampling rate or playback speed (rate independence holds by
construction, not only approximately).  Inside one orthant of ``h`` (signs of
the fed-back states fixed) the right-hand side is affine,
``dh/ds = a - M h`` with ``a = A dU`` and
``M = B diag(|dU|) + Gamma diag(dU o sign(h^))``, so one step is solved by the
Taylor series of the matrix exponential, ``h(1) = h + phi(-M) (a - M h)``,
truncated where the next term is below 1e-17 of the state (the order adapts
to the step: 3 matrix-vector products at the paper's 10 kHz rates).  Steps
whose Lipschitz bound ``eps = max |B|+|Gamma| * sum |dU|`` exceeds
``EPS_SUBSTEP`` are cut into equal sub-steps, so a 200 V jump in one sample
is integrated as accurately as a smooth ramp.  When a fed-back state changes
sign inside a step the step is split at the crossing (found by linear
interpolation) and finished with the new sign.

Speed comes from specialisation: a kernel is generated per shape (n outputs,
k inputs) with every matrix entry in a local scalar, compiled by numba and
cached on disk.  A generic loop version runs about four times slower (the
short loops cannot be unrolled at run time).

Conventions (also in the README):
- ``h^`` (paper Sec. III) is ``h`` truncated or zero-padded to length k: with
  k < n (under-actuated) only ``h_1..h_k`` feed back; with k > n
  (over-actuated) the padded states are zero, so columns j > n of B and
  Gamma have no effect.  Both cases reduce to: fed-back states are
  ``h_j, j < m = min(n, k)``.
- The B term multiplies the signed state ``h^_j`` (Eq. 4, 11, 23 and the
  monovariable Eq. 2, where ``beta |dU| h`` is the m = 1 Bouc-Wen term); Eq. 7
  prints ``|h^_j|`` there, which would make the B term act like a second
  Gamma term and break the loop's odd symmetry, so it is read as a typo.
  Likewise Eq. 23 labels ``diag(U)`` what Eq. 4 defines as ``diag(U-dot)``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import sys
import tempfile
import threading
from pathlib import Path
from types import ModuleType

KERNEL_VERSION = 1
EPS_SUBSTEP = 0.05
TAYLOR_TOL = 1e-15
MAX_DIM = 12

_lock = threading.Lock()


def _cache_root() -> Path:
    env = os.environ.get("MBWPIPE_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "mbwpipe"


# --------------------------------------------------------------------------
# source generation
# --------------------------------------------------------------------------


def _order_limits() -> list[float]:
    """Largest ``ep`` for which p Taylor terms suffice, p = 1, 2, ...

    With ``ep <= EPS_SUBSTEP`` the last order is never exceeded."""
    out = []
    p = 1
    while True:
        lim = (TAYLOR_TOL * math.factorial(p + 1)) ** (1.0 / (p + 1))
        out.append(lim)
        if lim >= EPS_SUBSTEP:
            return out
        p += 1


def _block(n: int, m: int, frac: str, sign: str, src: str, dst: str, ind: str, *, compact: bool = False) -> list[str]:
    """Lines of one exact affine step over a fraction ``frac`` of dU.

    Reads state ``{src}{i}`` and signs ``{sign}{j}``, writes ``{dst}{i}``.
    ``compact``: the Horner recursion as a run-time loop (same numbers,
    shorter code: for the rare sign-change paths, which compile faster).
    """
    L: list[str] = []
    for j in range(m):
        L.append(f"d{j} = du{j} * {frac}")
        L.append(f"e{j} = {sign}{j} * d{j}")
        L.append(f"ad{j} = abs(d{j})")
    for i in range(n):
        for j in range(m):
            L.append(f"M{i}_{j} = B{i}_{j} * ad{j} + G{i}_{j} * e{j}")
    for i in range(n):
        terms = " - ".join(f"M{i}_{j} * {src}{j}" for j in range(m))
        L.append(f"r{i} = a{i} * {frac} - {terms}" if m else f"r{i} = a{i} * {frac}")
    for i in range(n):
        L.append(f"v{i} = r{i}")
    L.append(f"ep = eps * {frac}")
    # p terms of phi leave a remainder of about ep**(p+1)/(p+1)! of the state:
    # take the smallest p whose remainder is below TAYLOR_TOL; the Horner
    # recursion v <- r - M v / (l + 1), l = p-1 .. 1, is unrolled per order.
    limits = _order_limits()
    if compact:
        L.append(f"p = {len(limits) + 1}")
        for p in range(len(limits), 0, -1):
            L.append(f"if ep <= {limits[p - 1]!r}:")
            L.append(f"    p = {p}")
        L.append("for l in range(p - 1, 0, -1):")
        L.append("    c = 1.0 / (l + 1)")
        for i in range(n):
            terms = " + ".join(f"M{i}_{j} * v{j}" for j in range(m))
            L.append(f"    w{i} = r{i} - c * ({terms})")
        for i in range(n):
            L.append(f"    v{i} = w{i}")
        for i in range(n):
            L.append(f"{dst}{i} = {src}{i} + v{i}")
        return [ind + x for x in L]
    for p in range(1, len(limits) + 2):
        head = "if" if p == 1 else "elif"
        L.append(f"{head} ep <= {limits[p - 1]!r}:" if p <= len(limits) else "else:")
        if p == 1:
            L.append("    pass")
        for l in range(p - 1, 0, -1):
            c = 1.0 / (l + 1)
            for i in range(n):
                terms = " + ".join(f"M{i}_{j} * v{j}" for j in range(m))
                L.append(f"    w{i} = r{i} - {c!r} * ({terms})")
            for i in range(n):
                L.append(f"    v{i} = w{i}")
    for i in range(n):
        L.append(f"{dst}{i} = {src}{i} + v{i}")
    return [ind + x for x in L]


def _constants(n: int, k: int, m: int) -> list[str]:
    """Lines loading the model matrices into local scalars (and the Lipschitz bound)."""
    L: list[str] = []
    for name in ("D", "A", "B", "G"):
        for i in range(n):
            for j in range(k if name in "DA" else m):
                L.append(f"    {name}{i}_{j} = {name}[{i}, {j}]")
    L.append("    Lmax = 0.0")
    for i in range(n):
        for j in range(m):
            L.append(f"    Lmax = max(Lmax, abs(B{i}_{j}) + abs(G{i}_{j}))")
    return L



PHI_SERIES_MAX = 0.5  # |x| below which phi_1, phi_2 come from their Taylor series


def _phi_limits() -> list[float]:
    """Largest |x| for which K series terms give phi_1(x) to 1e-17, K = 1, 2, ..."""
    out = []
    K = 1
    while True:
        lim = (1e-17 * math.factorial(K + 1)) ** (1.0 / K)
        out.append(lim)
        if lim >= PHI_SERIES_MAX:
            return out
        K += 1


def _phi_lines(ind: str) -> list[str]:
    """Lines setting zp1 = (1 - e^-zx)/zx and zp2 = (zx - 1 + e^-zx)/zx^2 from zx.

    Series with the fewest terms K that reach 1e-17 for |zx| (a run-time
    Horner loop keeps the generated code short), exponentials beyond.
    """
    limits = _phi_limits()
    inv = ", ".join(repr(1.0 / math.factorial(q)) for q in range(len(limits) + 3))
    L = [f"{ind}zax = abs(zx)"]
    L.append(f"{ind}if zax <= {limits[-1]!r}:")
    L.append(f"{ind}    zK = {len(limits)}")
    for K, lim in enumerate(limits[:-1], start=1):
        L.append(f"{ind}    {'if' if K == 1 else 'elif'} zax <= {lim!r}:")
        L.append(f"{ind}        zK = {K}")
    L.append(f"{ind}    zc1 = ({inv},)[zK]")
    L.append(f"{ind}    zc2 = ({inv},)[zK + 1]")
    L.append(f"{ind}    zp1 = zc1")
    L.append(f"{ind}    zp2 = zc2")
    L.append(f"{ind}    for zk in range(zK - 2, -1, -1):")
    L.append(f"{ind}        zc1 = zc1 * (zk + 2)")
    L.append(f"{ind}        zc2 = zc2 * (zk + 3)")
    L.append(f"{ind}        zp1 = zc1 - zx * zp1")
    L.append(f"{ind}        zp2 = zc2 - zx * zp2")
    L.append(f"{ind}else:")
    L.append(f"{ind}    zem = math.expm1(-zx)")
    L.append(f"{ind}    zp1 = -zem / zx")
    L.append(f"{ind}    zp2 = (zx + zem) / (zx * zx)")
    return L


def _single(n: int, k: int, m: int, j: int, ind: str) -> list[str]:
    """Lines of one sample step when input j alone moves (``du{j}`` != 0, the others 0).

    Only h_j is fed back, so the step is solved in closed form: with x = M_jj
    over the fraction and phi_1, phi_2 the exponential functions,
    h_i += A_ij dU - M_ij (A_jj dU phi_2(x) + h_j phi_1(x)) for every i.  A
    sign change of h_j is located exactly (log1p of the linear estimate)
    and the step finished with the new sign.
    """
    L: list[str] = [f"{ind}zd = du{j}", f"{ind}zad = abs(zd)"]
    if j >= m:  # no fed-back state of this input: the state moves linearly
        for i in range(n):
            L.append(f"{ind}h{i} = h{i} + A{i}_{j} * zd")
        return L

    def update(frac: str, ind2: str) -> list[str]:
        out = [f"{ind2}zx = (B{j}_{j} * zad + G{j}_{j} * zsg * zd) * {frac}"]
        out += _phi_lines(ind2)
        out.append(f"{ind2}zI = A{j}_{j} * zd * {frac} * zp2 + h{j} * zp1")
        for i in range(n):
            out.append(f"{ind2}zn{i} = h{i} + (A{i}_{j} * zd - (B{i}_{j} * zad + G{i}_{j} * zsg * zd) * zI) * {frac}")
        return out

    L.append(f"{ind}zsg = 1.0 if h{j} >= 0.0 else -1.0")
    L.append(f"{ind}zrem = 1.0")
    L.append(f"{ind}for zit in range(4):")
    ind2 = ind + "    "
    L += update("zrem", ind2)
    L.append(f"{ind2}if zsg * zn{j} < 0.0 and zit < 3:")
    ind3 = ind2 + "    "
    # h_j(s) = h* + (h_j - h*) exp(-x s) crosses 0 at s = log1p(y) / x, y = -h_j x / (A_jj dU)
    L.append(f"{ind3}zr = -h{j} / (A{j}_{j} * zd * zrem)")
    L.append(f"{ind3}zy = zr * zx")
    L.append(f"{ind3}zg = 1.0 - 0.5 * zy if abs(zy) < 1e-8 else (math.log1p(zy) / zy if zy > -1.0 else 1.0)")
    L.append(f"{ind3}zs = min(max(zr * zg, 0.0), 1.0) * zrem")
    L += update("zs", ind3)
    for i in range(n):
        L.append(f"{ind3}h{i} = zn{i}")
    L.append(f"{ind3}h{j} = 0.0")
    L.append(f"{ind3}zsg = -zsg")
    L.append(f"{ind3}zrem = zrem - zs")
    L.append(f"{ind3}if zrem <= 0.0:")
    L.append(f"{ind3}    break")
    L.append(f"{ind2}else:")
    for i in range(n):
        L.append(f"{ind3}h{i} = zn{i}")
    L.append(f"{ind3}break")
    return L


def _step(n: int, k: int, m: int, ind: str) -> list[str]:
    """Lines of one sample step: reads ``du{j}`` (V), updates ``h{i}`` (µm) in place.

    Sets ``bad = True`` on a non-finite step (the state is then kept).
    """
    L: list[str] = []
    L.append(ind + "s1 = " + " + ".join(f"abs(du{j})" for j in range(k)))
    L.append(f"{ind}if not s1 < 1e300:")
    L.append(f"{ind}    bad = True")
    L.append(f"{ind}    s1 = 0.0")
    # one input alone moving (the paper's protocol): closed form
    for j in range(k):
        L.append(f"{ind}{'if' if j == 0 else 'elif'} s1 > 0.0 and s1 == abs(du{j}):")
        L += _single(n, k, m, j, ind + "    ")
    L.append(f"{ind}elif s1 > 0.0:")
    ind2 = ind + "    "
    L.append(f"{ind2}eps = Lmax * s1")
    L.append(f"{ind2}ns = 1")
    L.append(f"{ind2}if eps > {EPS_SUBSTEP!r}:")
    L.append(f"{ind2}    ns = int(math.ceil(eps / {EPS_SUBSTEP!r}))")
    L.append(f"{ind2}    eps = eps / ns")
    L.append(f"{ind2}fs = 1.0 / ns")
    for i in range(n):
        terms = " + ".join(f"A{i}_{j} * du{j}" for j in range(k))
        L.append(f"{ind2}a{i} = ({terms}) * fs")
    for j in range(k):
        L.append(f"{ind2}du{j} = du{j} * fs")
    L.append(f"{ind2}for sub in range(ns):")
    ind3 = ind2 + "    "
    for j in range(m):
        L.append(f"{ind3}sg{j} = 1.0 if h{j} >= 0.0 else -1.0")
    # integrate the remaining fraction of the sub-step; when a fed-back state
    # would change sign, stop at its crossing, flip its sign, and go on
    L.extend(_block(n, m, "1.0", "sg", "h", "c", ind3))
    cond = " or ".join(f"sg{j} * c{j} < 0.0" for j in range(m))
    L.append(f"{ind3}if not ({cond}):")
    for i in range(n):
        L.append(f"{ind3}    h{i} = c{i}")
    L.append(f"{ind3}else:")
    ind3 = ind3 + "    "
    L.append(f"{ind3}rem = 1.0")
    L.append(f"{ind3}for it in range({2 * m + 2}):")
    ind4 = ind3 + "    "
    L.extend(_block(n, m, "rem", "sg", "h", "c", ind4, compact=True))
    cond = " or ".join(f"sg{j} * c{j} < 0.0" for j in range(m))
    L.append(f"{ind4}if not ({cond}):")
    for i in range(n):
        L.append(f"{ind4}    h{i} = c{i}")
    L.append(f"{ind4}    break")
    L.append(f"{ind4}sc = 1.0")
    L.append(f"{ind4}jc = -1")
    for j in range(m):
        L.append(f"{ind4}if sg{j} * c{j} < 0.0:")
        L.append(f"{ind4}    tc = h{j} / (h{j} - c{j})")
        L.append(f"{ind4}    if tc < sc:")
        L.append(f"{ind4}        sc = tc")
        L.append(f"{ind4}        jc = {j}")
    # the crossing fraction: linear guess, then Newton on h_jc(part) = 0
    # (dh/ds = a - M h is known exactly inside the orthant); if another state
    # turns out to cross before it, that one is refined instead
    L.append(f"{ind4}part = rem * sc")
    L.append(f"{ind4}for att in range({m + 1}):")
    ind5 = ind4 + "    "
    L.append(f"{ind5}for nw in range(4):")
    ind6 = ind5 + "    "
    L.extend(_block(n, m, "part", "sg", "h", "x", ind6, compact=True))
    for j in range(m):
        L.append(f"{ind6}if jc == {j}:")
        terms = " - ".join(f"(B{j}_{l} * abs(du{l}) + G{j}_{l} * sg{l} * du{l}) * x{l}" for l in range(m))
        L.append(f"{ind6}    slope = a{j} - {terms}")
        L.append(f"{ind6}    val = x{j}")
    L.append(f"{ind6}if slope == 0.0:")
    L.append(f"{ind6}    break")
    L.append(f"{ind6}part = min(max(part - val / slope, 0.0), rem)")
    L.extend(_block(n, m, "part", "sg", "h", "x", ind5, compact=True))
    L.append(f"{ind5}earlier = False")
    L.append(f"{ind5}part2 = part")
    L.append(f"{ind5}jc2 = jc")
    for j in range(m):
        L.append(f"{ind5}if jc != {j} and sg{j} * x{j} < 0.0:")
        L.append(f"{ind5}    tc = part * h{j} / (h{j} - x{j})")
        L.append(f"{ind5}    if tc < part2:")
        L.append(f"{ind5}        part2 = tc")
        L.append(f"{ind5}        jc2 = {j}")
        L.append(f"{ind5}    earlier = True")
    L.append(f"{ind5}if not earlier:")
    L.append(f"{ind5}    break")
    L.append(f"{ind5}part = part2")
    L.append(f"{ind5}jc = jc2")
    for i in range(n):
        L.append(f"{ind4}h{i} = x{i}")
    for j in range(m):
        L.append(f"{ind4}if jc == {j}:")
        L.append(f"{ind4}    sg{j} = -sg{j}")
        L.append(f"{ind4}    h{j} = 0.0")
    L.append(f"{ind4}rem = rem - part")
    L.append(f"{ind4}if it == {2 * m + 1}:")
    L.extend(_block(n, m, "rem", "sg", "h", "c", ind4 + "    ", compact=True))
    for i in range(n):
        L.append(f"{ind4}    h{i} = c{i}")
    return L


def _header(n: int, k: int, what: str) -> list[str]:
    return [
        f'"""Generated by mbwpipe._kernels (version {KERNEL_VERSION}): {what} for n={n}, k={k}. Do not edit."""',
        "import math",
        "from numba import njit",
        "",
        "",
    ]


_JIT = '@njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})'


def kernel_source(n: int, k: int) -> str:
    """Python source of the specialised path kernel for n outputs, k inputs."""
    m = min(n, k)
    L = _header(n, k, "path kernel") + [
        _JIT,
        "def path(D, A, B, G, U, hinit, H, Y):",
        "    N = U.shape[0]",
        "    wh = H.shape[0] == N",
        "    bad = False",
    ]
    L += _constants(n, k, m)
    for i in range(n):
        L.append(f"    h{i} = hinit[{i}]")
        L.append("    if wh:")
        L.append(f"        H[0, {i}] = h{i}")
        terms = " + ".join(f"D{i}_{j} * U[0, {j}]" for j in range(k))
        L.append(f"    Y[0, {i}] = {terms} - h{i}")
    for j in range(k):
        L.append(f"    up{j} = U[0, {j}]")
    L.append("    for q in range(1, N):")
    ind = "        "
    for j in range(k):
        L.append(f"{ind}un{j} = U[q, {j}]")
        L.append(f"{ind}du{j} = un{j} - up{j}")
        L.append(f"{ind}up{j} = un{j}")
    L += _step(n, k, m, ind)
    L.append(f"{ind}if wh:")
    for i in range(n):
        L.append(f"{ind}    H[q, {i}] = h{i}")
    for i in range(n):
        terms = " + ".join(f"D{i}_{j} * un{j}" for j in range(k))
        L.append(f"{ind}Y[q, {i}] = {terms} - h{i}")
    L.append("    return not bad")
    return "\n".join(L) + "\n"


def _command(n: int, j: int, out: str, state: str, ind: str) -> list[str]:
    """Lines of command j, ``{out}{j} = clip(P_j . (r + {state}))`` (Eq. 17-18), flagging ``sat``."""
    var = f"{out}{j}"
    terms = " + ".join(f"P{j}_{i} * (r{i}_ + {state}{i})" for i in range(n))
    return [f"{ind}{var} = {terms}",
            f"{ind}if {var} > lim{j}:", f"{ind}    {var} = lim{j}", f"{ind}    sat = True",
            f"{ind}elif {var} < -lim{j}:", f"{ind}    {var} = -lim{j}", f"{ind}    sat = True"]


def compensator_source(n: int, k: int) -> str:
    """Python source of the inverse-multiplicative compensator (Eq. 17-18) for n outputs, k inputs.

    ``comp(P, D, A, B, G, R, lim, hinit, exact, maxit, tol, U, H, Y, stats)``:
    for each sample q, causally, the command ``u = clip(P (r_q + h(u)))``
    with ``P`` = D^-1 or D^+ (k x n), ``r_q`` the reference (µm) and ``h(u)``
    the model state after moving from the previous command to ``u``.
    ``exact``: the algebraic loop is solved by fixed-point iteration (start:
    the state extrapolated from the last two samples) to ``tol`` V, at most
    ``maxit`` times; otherwise ``u = clip(P (r_q + h_{q-1}))`` (previous-step
    state) and the state advances with it.  Writes U (N, k) V, H (N, n) and
    the model output Y (N, n) µm; stats = [saturated samples, unconverged
    samples, total iterations].
    """
    m = min(n, k)
    L = _header(n, k, "compensator") + [
        _JIT,
        "def comp(P, D, A, B, G, R, lim, hinit, exact, maxit, tol, U, H, Y, stats):",
        "    N = R.shape[0]",
        "    bad = False",
        "    nsat = 0",
        "    nbad = 0",
        "    nit = 0",
    ]
    L += _constants(n, k, m)
    for j in range(k):
        for i in range(n):
            L.append(f"    P{j}_{i} = P[{j}, {i}]")
        L.append(f"    lim{j} = lim[{j}]")
        L.append(f"    up{j} = 0.0")
    for i in range(n):
        L.append(f"    h{i} = hinit[{i}]")
        L.append(f"    hp{i} = hinit[{i}]")
    L.append("    for q in range(N):")
    ind = "        "
    for i in range(n):
        L.append(f"{ind}hs{i} = h{i}")
        L.append(f"{ind}r{i}_ = R[q, {i}]")
        # extrapolated state: a first guess of h(u) for the fixed point
        L.append(f"{ind}g{i} = 2.0 * h{i} - hp{i} if exact else h{i}")
    L.append(f"{ind}sat = False")
    for j in range(k):
        L += _command(n, j, "u", "g", ind)
    L.append(f"{ind}its = maxit if exact else 1")
    L.append(f"{ind}conv = not exact")
    L.append(f"{ind}for fp in range(its):")
    ind2 = ind + "    "
    for i in range(n):
        L.append(f"{ind2}h{i} = hs{i}")
    for j in range(k):
        L.append(f"{ind2}du{j} = u{j} - up{j}")
    L += _step(n, k, m, ind2)
    L.append(f"{ind2}nit += 1")
    L.append(f"{ind2}if not exact:")
    L.append(f"{ind2}    break")
    L.append(f"{ind2}sat = False")
    L.append(f"{ind2}diff = 0.0")
    for j in range(k):
        L += _command(n, j, "v", "h", ind2)
        L.append(f"{ind2}diff = max(diff, abs(v{j} - u{j}))")
        L.append(f"{ind2}u{j} = v{j}")
    L.append(f"{ind2}if diff <= tol:")
    L.append(f"{ind2}    conv = True")
    L.append(f"{ind2}    break")
    L.append(f"{ind}if exact:")
    # the state that goes with the final command
    for i in range(n):
        L.append(f"{ind}    h{i} = hs{i}")
    for j in range(k):
        L.append(f"{ind}    du{j} = u{j} - up{j}")
    L += _step(n, k, m, ind + "    ")
    L.append(f"{ind}if sat:")
    L.append(f"{ind}    nsat += 1")
    L.append(f"{ind}if not conv:")
    L.append(f"{ind}    nbad += 1")
    for j in range(k):
        L.append(f"{ind}U[q, {j}] = u{j}")
        L.append(f"{ind}up{j} = u{j}")
    for i in range(n):
        L.append(f"{ind}hp{i} = hs{i}")
        L.append(f"{ind}H[q, {i}] = h{i}")
        terms = " + ".join(f"D{i}_{j} * u{j}" for j in range(k))
        L.append(f"{ind}Y[q, {i}] = {terms} - h{i}")
    L.append("    stats[0] = nsat")
    L.append("    stats[1] = nbad")
    L.append("    stats[2] = nit")
    L.append("    return not bad")
    return "\n".join(L) + "\n"


_SOURCES = {"path": kernel_source, "comp": compensator_source}
_modules_by_kind: dict[tuple[str, int, int], ModuleType] = {}


def _load(kind: str, n: int, k: int) -> ModuleType:
    src = _SOURCES[kind](n, k)
    digest = hashlib.sha256(src.encode()).hexdigest()[:12]
    folder = _cache_root() / f"kernels-v{KERNEL_VERSION}"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"bw_{kind}_{n}x{k}_{digest}.py"
    if not path.exists():
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "w") as fh:
            fh.write(src)
        os.replace(tmp, path)
    name = f"_mbwpipe_bw_{kind}_{n}x{k}_{digest}"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _kernel(kind: str, n: int, k: int) -> ModuleType:
    if not (1 <= n <= MAX_DIM and 1 <= k <= MAX_DIM):
        raise ValueError(f"model size {n}x{k} outside the supported 1..{MAX_DIM}")
    key = (kind, n, k)
    with _lock:
        mod = _modules_by_kind.get(key)
        if mod is None:
            mod = _load(kind, n, k)
            _modules_by_kind[key] = mod
    return mod


def path_kernel(n: int, k: int):
    """The compiled path kernel ``ok = path(D, A, B, G, U, h0, H, Y)`` for shape (n, k).

    ``U`` (N, k) in V and ``h0`` (n,) in µm are read; ``Y`` (N, n) in µm is
    written with the output ``D U - h`` and, when ``H`` has N rows, ``H``
    (N, n) in µm with the state after each sample (``H[0] = h0``); pass a
    (1, n) array to skip it.  Returns False if ``U`` held a non-finite step
    (the state is then left unchanged at that sample).
    """
    return _kernel("path", n, k).path


def compensator_kernel(n: int, k: int):
    """The compiled compensator ``comp(...)`` for shape (n, k); see :func:`compensator_source`."""
    return _kernel("comp", n, k).comp
