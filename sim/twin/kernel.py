"""The twin's per-row work compiled: the model, the step test's window, the CUSUMs.

``TwinModel.step`` and the detector's sliding sums are numpy over a batch, but a batch
of 100 rows (10 Hz at 1 kHz) spends most of its time in the ~100 numpy calls' overhead:
about 10 µs a row on this machine, where issue 27 allows 1 µs (10 % of a tick). Here
the same arithmetic runs row by row in one numba-compiled call per batch, its state
carried in one float64 vector: ``TwinModel.step`` and ``Detector`` stay its reference
(a test holds them equal) and the path taken without numba. Like ``sim.plant.kernel``
everything numba compiles is in this one file (its cache checks only the function's
own file). Per row, in the order of ``TwinModel.step``:

1. the target change and its time enter the servo's memory: ĝ = T − Σ_j c(τ_j) ΔT_{k−j},
   and the gauge residual's variance σ² + Σ_j b(τ_j) |ΔT_{k−j}|, c and b read between
   taps at each change's age τ_j in periods (``sim.twin.servo``, ``NoiseModel``);
2. the gauges' change (less the dead band) enters the probes' memory: the factor on
   their covariance, 1 + Σ_j b_j m_{k−j}; both blurs widened for a row read off the
   period's grid (``sim.twin.model.off_grid_factor``);
3. the applied model's pose (A l, + C (l ⊗ l)), its exact gaps (``ProbeMap.gaps``) and
   the residual map's monomials (``ResidualMap``): the probe residual;
4. with the detector: the NIS of the gauges and of the whitened probes summed over the
   last W rows, and the 12 CUSUMs (``Detector``), each carried on at most 2h.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np

from sim.types import FloatArray

_log = logging.getLogger(__name__)

# Columns of a row of the output: gauge residual 3, its variance 3, predicted gauge 3,
# probe residual 3, the probes' covariance factor, their displacement 3, gauges 3, t;
# the pose residual 3; each group's NIS / threshold 4, CUSUM / h 4 (its leading side's),
# the first row of that CUSUM's run 4 and its h 4; then the gain tests' sums since the
# start (``G_*``).
O_RG, O_VG, O_PG, O_RP, O_SC, O_DP, O_LG, O_T = 0, 3, 6, 9, 12, 13, 16, 19
O_POSE, O_NIS, O_CUSUM, O_RUN, O_H, O_GAIN = 20, 23, 27, 31, 35, 39
# the gain sums: per gauge (6 each) w, w·s, w·r, w·s², w·s·r, w·r² (w = 1/variance, s the
# predicted gauge less 5 µm); the probes' ω, ω·r (3), ω·rᵀQr, then per gain signature
# (7: ``sim.twin.hypotheses.GAIN_SIGNALS``) ω·s (3), ω·sᵀQr, ω·sᵀQs (Q = Σ⁻¹, ω = 1/factor)
G_GAUGE, G_PROBE, G_HYP, N_GAIN = 0, 18, 23, 58
N_OUT = O_GAIN + N_GAIN
SIGNATURE_CENTER_UM = 5.0  # the gauges' regressors less mid-stroke: smaller sums, same fit
# integer offsets into the parameters (``off``), built by ``sim.twin.fast.pack``
(F_LAG, F_BLUR, F_SIG, F_A, F_C, F_N, F_PERP, F_NP, F_G0, F_PQ, F_RINV, F_COEF, F_PBLUR,
 F_WHITE, F_MATCH, F_LIM, F_Q, F_PA, F_K, F_H) = range(20)  # fmt: skip
# integers: taps, features, map order, probe lags, step window, detect, quadratic, the
# servo's memory in rows
(I_TAPS, I_FEAT, I_ORDER, I_LAGS, I_W, I_DETECT, I_QUAD, I_MEM) = range(20, 28)  # fmt: skip
N_OFF = 28
# scalars at the start of the parameters (the servo's period in s, the off-grid gain)
P_CENTER, P_SCALE, P_DEAD, P_PERIOD, P_OFF_GRID = 0, 1, 2, 3, 4
_URAD = 1e-6


def state_size(memory: int, lags: int, window: int) -> int:
    """Length of the state vector (``state_offsets``)."""
    return state_offsets(memory, lags, window)[11]


def _state_offsets(memory: int, lags: int, window: int) -> tuple[int, ...]:
    """last target 3, target changes memory x 3 (oldest first), last gauge 3, gauge moves
    lags, NIS terms window x 4, their sums 4, the ring's position, CUSUMs 12, their runs'
    first rows 12, the gain sums N_GAIN, rows seen, started; the end; and the changes'
    times (memory, oldest first) between the changes and the last gauge."""
    dt = 3
    times = dt + 3 * memory
    lastg = times + memory
    moves = lastg + 3
    nis = moves + lags
    sums = nis + 4 * window
    pos = sums + 4
    cus = pos + 1
    run = cus + 12
    gain = run + 12
    row = gain + N_GAIN
    started = row + 1
    return (0, dt, lastg, moves, nis, sums, pos, cus, run, row, started, started + 1, gain,
            times)  # fmt: skip


def _servo(st: FloatArray, par: FloatArray, off: FloatArray, t: FloatArray, tg: FloatArray,
           k: int, out: FloatArray, o: FloatArray) -> None:  # fmt: skip
    """Step 1 for row k into out[k]; o are the state offsets."""
    n, mem = int(off[I_TAPS]), int(off[I_MEM])
    lag, blur, sig = int(off[F_LAG]), int(off[F_BLUR]), int(off[F_SIG])
    dt, times = int(o[1]), int(o[13])
    for j in range(mem - 1):  # shift: oldest first
        st[times + j] = st[times + j + 1]
    st[times + mem - 1] = t[k]
    widen = _off_grid(st, par, times + mem - 1)
    for i in range(3):
        change = tg[k, i] - st[i]
        st[i] = tg[k, i]
        for j in range(mem - 1):
            st[dt + 3 * j + i] = st[dt + 3 * (j + 1) + i]
        st[dt + 3 * (mem - 1) + i] = change
        track = 0.0
        var = 0.0
        for j in range(mem):  # newest first, until a change is older than the taps
            age = (t[k] - st[times + mem - 1 - j]) / par[P_PERIOD]
            if age >= n:
                break
            d = st[dt + 3 * (mem - 1 - j) + i]
            m = max(int(age), 0)
            f = age - m
            track += (1.0 - f) * par[lag + n * i + m] * d
            var += (1.0 - f) * par[blur + n * i + n - 1 - m] * abs(d)  # blur: oldest tap first
            if m + 1 < n:
                track += f * par[lag + n * i + m + 1] * d
                var += f * par[blur + n * i + n - 2 - m] * abs(d)
        out[k, 6 + i] = tg[k, i] - track
        out[k, 3 + i] = par[sig + i] * par[sig + i] + widen * var


def _off_grid(st: FloatArray, par: FloatArray, newest: int) -> float:
    """The factor on this row's blur, from its interval to the row before (the times at
    st[newest − 1], st[newest]): ``sim.twin.model.off_grid_factor``."""
    x = float((st[newest] - st[newest - 1]) / par[P_PERIOD] - 1.0)
    return 1.0 + float(par[P_OFF_GRID]) * x * x


def _moves(st: FloatArray, par: FloatArray, off: FloatArray, g: FloatArray, k: int,
           out: FloatArray, o: FloatArray) -> None:  # fmt: skip
    """Step 2 for row k: the factor on the probes' covariance into out[k, 12]."""
    lags, lastg, moves = int(off[I_LAGS]), int(o[2]), int(o[3])
    m = 0.0
    for i in range(3):
        m += max(abs(g[k, i] - st[lastg + i]) - par[P_DEAD], 0.0)
        st[lastg + i] = g[k, i]
    blur = 0.0
    pb = int(off[F_PBLUR])
    for j in range(lags - 1):
        st[moves + j] = st[moves + j + 1]
        blur += par[pb + j] * st[moves + j]
    st[moves + lags - 1] = m
    newest = int(o[13]) + int(off[I_MEM]) - 1
    out[k, 12] = 1.0 + _off_grid(st, par, newest) * (blur + par[pb + lags - 1] * m)


def _gaps(par: FloatArray, off: FloatArray, g: FloatArray, k: int, sc: FloatArray) -> None:
    """Step 3: the applied model's pose, its exact gaps plus the residual map into
    sc[3:6] (sc: scratch, the pose in sc[0:3], the map's u in sc[6:9])."""
    a, c = int(off[F_A]), int(off[F_C])
    pose = sc[0:3]
    gaps = sc[3:6]
    for r in range(3):
        acc = 0.0
        for i in range(3):
            acc += par[a + 3 * r + i] * g[k, i]
        if off[I_QUAD] > 0:
            t = 0
            for i in range(3):
                for j in range(i, 3):
                    acc += par[c + 6 * r + t] * g[k, i] * g[k, j]
                    t += 1
        pose[r] = acc
    gam = pose[2] * _URAD
    inv_cos, tan = 1.0 / np.cos(gam), np.tan(gam)
    nn, pp, npp, g0, pq = (
        int(off[F_N]),
        int(off[F_PERP]),
        int(off[F_NP]),
        int(off[F_G0]),
        int(off[F_PQ]),
    )
    for j in range(3):
        nt = par[nn + 2 * j] * pose[0] + par[nn + 2 * j + 1] * pose[1]
        pt = par[pp + 2 * j] * pose[0] + par[pp + 2 * j + 1] * pose[1]
        gaps[j] = (
            nt + par[g0 + j] - par[npp + j] + par[npp + j] * inv_cos + tan * (pt - par[pq + j])
        )
    _add_map(par, off, g, k, sc)


def _add_map(par: FloatArray, off: FloatArray, g: FloatArray, k: int, sc: FloatArray) -> None:
    """The residual map's monomials (constant, u, then degree 2 and 3 in
    combinations-with-replacement order) times its coefficients, added to sc[3:6]."""
    order, coef = int(off[I_ORDER]), int(off[F_COEF])
    gaps = sc[3:6]
    u = sc[6:9]
    for i in range(3):
        u[i] = (g[k, i] - par[P_CENTER]) / par[P_SCALE]
    for j in range(3):
        gaps[j] += par[coef + j]
    f = 1
    if order >= 1:
        for i in range(3):
            for j in range(3):
                gaps[j] += par[coef + 3 * (f + i) + j] * u[i]
        f += 3
    if order >= 2:
        for i in range(3):
            for i2 in range(i, 3):
                v = u[i] * u[i2]
                for j in range(3):
                    gaps[j] += par[coef + 3 * f + j] * v
                f += 1
    if order >= 3:
        for i in range(3):
            for i2 in range(i, 3):
                for i3 in range(i2, 3):
                    v = u[i] * u[i2] * u[i3]
                    for j in range(3):
                        gaps[j] += par[coef + 3 * f + j] * v
                    f += 1


def _probe(st: FloatArray, par: FloatArray, off: FloatArray, g: FloatArray, p: FloatArray,
           k: int, out: FloatArray, sc: FloatArray) -> None:  # fmt: skip
    """Step 3 for row k into out[k]: probe residual, displacement, pose residual."""
    _gaps(par, off, g, k, sc)
    g0, rinv = int(off[F_G0]), int(off[F_RINV])
    for j in range(3):
        out[k, 9 + j] = p[k, j] - sc[3 + j]
        out[k, 13 + j] = sc[3 + j] - par[g0 + j]
    for r in range(3):
        acc = 0.0
        for j in range(3):
            acc += par[rinv + 3 * r + j] * out[k, 9 + j]
        out[k, O_POSE + r] = acc


def _nis(st: FloatArray, par: FloatArray, off: FloatArray, k: int, out: FloatArray,
         o: FloatArray) -> None:  # fmt: skip
    """Step 4a: each group's NIS over the last W rows / its threshold into out[k]."""
    w, white, lim = int(off[I_W]), int(off[F_WHITE]), int(off[F_LIM])
    ring, sums, pos_at = int(o[4]), int(o[5]), int(o[6])
    pos = int(st[pos_at])
    q = 0.0
    for c in range(3):
        acc = 0.0
        for j in range(3):
            acc += out[k, 9 + j] * par[white + 3 * j + c]  # r @ W
        q += acc * acc
    for c in range(4):
        term = q / out[k, 12] if c == 3 else out[k, c] * out[k, c] / out[k, 3 + c]
        st[sums + c] += term - st[ring + 4 * pos + c]
        st[ring + 4 * pos + c] = term
        out[k, O_NIS + c] = st[sums + c] / par[lim + c]
    st[pos_at] = (pos + 1) % w


def _cusum(st: FloatArray, par: FloatArray, off: FloatArray, k: int, out: FloatArray,
           o: FloatArray) -> None:  # fmt: skip
    """Step 4b: the 12 CUSUMs (each residual's two sides, its own k and h), each group's
    level (the largest S / h), the first row of that CUSUM's run and its h into out[k]."""
    cus, run, row = int(o[7]), int(o[8]), int(o[9])
    sig, match, fk, fh = int(off[F_SIG]), int(off[F_MATCH]), int(off[F_K]), int(off[F_H])
    for c in range(6):
        if c < 3:
            w = par[sig + c] * par[sig + c] / out[k, 3 + c]
            z = out[k, c] / par[sig + c]
        else:
            w = 1.0 / out[k, 12]
            z = 0.0
            for j in range(3):
                z += out[k, 9 + j] * par[match + 3 * j + (c - 3)]
        kk, h = par[fk + c], par[fh + c]
        for side in range(2):
            i = c + 6 * side
            s = st[cus + i] + w * ((z if side == 0 else -z) - kk)
            s = min(max(s, 0.0), 2.0 * h)
            st[cus + i] = s
            if s <= 0.0:
                st[run + i] = st[row] + 1.0
    for gr in range(4):
        best, at = -1.0, 0
        lo, hi = (gr, gr + 1) if gr < 3 else (3, 6)
        for c in range(lo, hi):
            for side in range(2):
                ratio = st[cus + c + 6 * side] / par[fh + c]
                if ratio > best:
                    best, at = ratio, c + 6 * side
        out[k, O_CUSUM + gr] = best
        out[k, O_RUN + gr] = st[run + at]
        out[k, O_H + gr] = par[fh + at % 6]


def _gain_sums(st: FloatArray, par: FloatArray, off: FloatArray, k: int, out: FloatArray,
               at: int, sc: FloatArray) -> None:  # fmt: skip
    """Step 4c: this row's terms of the gain tests' sums (``G_*``) added to the running
    sums st[at:], which go into out[k]."""
    for i in range(3):
        w = 1.0 / out[k, O_VG + i]
        x, r = out[k, O_PG + i] - SIGNATURE_CENTER_UM, out[k, O_RG + i]
        terms = (w, w * x, w * r, w * x * x, w * x * r, w * r * r)
        for m in range(6):
            st[at + G_GAUGE + 6 * i + m] += terms[m]
    _probe_gain_sums(st, par, off, k, out, at, sc)
    for m in range(N_GAIN):
        out[k, O_GAIN + m] = st[at + m]


def _probe_gain_sums(st: FloatArray, par: FloatArray, off: FloatArray, k: int,
                     out: FloatArray, at: int, sc: FloatArray) -> None:  # fmt: skip
    """The probes' part of step 4c: ω, ω r, ω rᵀQr and each signature's three sums."""
    q, pa = int(off[F_Q]), int(off[F_PA])  # Q; then the actuators' v_i, Q v_i, v_iᵀQv_i
    om = 1.0 / out[k, O_SC]
    qr, qd = sc[0:3], sc[6:9]  # Q r, Q d (the scratch is done with)
    for a in range(3):
        qr[a], qd[a] = 0.0, 0.0
        for b in range(3):
            qr[a] += par[q + 3 * a + b] * out[k, O_RP + b]
            qd[a] += par[q + 3 * a + b] * out[k, O_DP + b]
    rqr, dqr, dqd = 0.0, 0.0, 0.0
    for a in range(3):
        rqr += out[k, O_RP + a] * qr[a]
        dqr += out[k, O_DP + a] * qr[a]
        dqd += out[k, O_DP + a] * qd[a]
    p0 = at + G_PROBE
    st[p0] += om
    for a in range(3):
        st[p0 + 1 + a] += om * out[k, O_RP + a]
    st[p0 + 4] += om * rqr
    for h in range(7):  # the signatures of ``hypotheses.gain_signatures``
        base = at + G_HYP + 5 * h
        if h < 3:  # probe h's gain: e_h d_h
            d = out[k, O_DP + h]
            st[base + h] += om * d
            st[base + 3] += om * d * qr[h]
            st[base + 4] += om * d * d * par[q + 4 * h]
        elif h < 6:  # actuator i's stroke after the gauge: v_i (l_i − 5)
            i = h - 3
            x = out[k, O_LG + i] - SIGNATURE_CENTER_UM
            vqr = 0.0
            for a in range(3):
                st[base + a] += om * par[pa + 3 * i + a] * x
                vqr += par[pa + 9 + 3 * i + a] * out[k, O_RP + a]
            st[base + 3] += om * x * vqr
            st[base + 4] += om * x * x * par[pa + 18 + i]
        else:  # the mechanism's: d
            for a in range(3):
                st[base + a] += om * out[k, O_DP + a]
            st[base + 3] += om * dqr
            st[base + 4] += om * dqd


def _rows(t: FloatArray, tg: FloatArray, g: FloatArray, p: FloatArray, par: FloatArray,
          off: FloatArray, st: FloatArray, out: FloatArray) -> None:  # fmt: skip
    """Steps 1-4 for every row of the batch, in place (see the module docstring)."""
    mem, lags, w = int(off[I_MEM]), int(off[I_LAGS]), int(off[I_W])
    o = np.empty(14)
    offsets = _state_offsets(mem, lags, w)
    for i in range(14):
        o[i] = offsets[i]
    sc = np.empty(9)
    started, row = int(o[10]), int(o[9])
    for k in range(t.shape[0]):
        if st[started] == 0.0:  # resting at the first row: no change behind it
            for i in range(3):
                st[i] = tg[k, i]
                st[int(o[2]) + i] = g[k, i]
                for j in range(mem):
                    st[int(o[1]) + 3 * j + i] = 0.0
            for j in range(mem):  # a regular grid before it
                st[int(o[13]) + j] = t[k] - (mem - j) * par[P_PERIOD]
            st[started] = 1.0
        _servo(st, par, off, t, tg, k, out, o)
        _moves(st, par, off, g, k, out, o)
        _probe(st, par, off, g, p, k, out, sc)
        for i in range(3):
            out[k, i] = g[k, i] - out[k, 6 + i]
            out[k, 16 + i] = g[k, i]
        out[k, 19] = t[k]
        if off[I_DETECT] > 0:
            _nis(st, par, off, k, out, o)
            _cusum(st, par, off, k, out, o)
            _gain_sums(st, par, off, k, out, int(o[12]), sc)
        st[row] += 1.0


state_offsets = _state_offsets  # for Python callers: the plain function, never compiled
_SCALAR = ("_off_grid", "_servo", "_moves", "_gaps", "_add_map", "_probe", "_nis", "_cusum",
           "_probe_gain_sums", "_gain_sums", "_state_offsets")  # fmt: skip


def _compile() -> Callable[..., None]:
    """numba's compiled ``_rows`` (cached), or without numba the plain Python one (the
    same results, ~100 times slower)."""
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a declared dependency
        return _rows
    g = globals()
    for name in _SCALAR:  # callees first, inlined into their callers
        g[name] = numba.njit(cache=True, nogil=True, inline="always")(g[name])
    try:
        rows: Callable[..., None] = numba.njit(cache=True, nogil=True)(g["_rows"])
    except RuntimeError as exc:  # no writable cache directory
        _log.warning("numba cannot cache the twin's kernel (%s)", exc)
        rows = numba.njit(cache=False, nogil=True)(g["_rows"])
    return rows


rows_interpreted = _rows  # with numba loaded its callees are compiled: a half-way reference
rows_compiled = _compile()
