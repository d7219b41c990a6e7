"""Closed-loop loose GPS/PNS EKF of the pedestrian hybrid (thesis §6.3.3, eq. 6.35–6.37).

The PNS is the primary navigator: speed ``v = A·MEAN + B·FREQ + C·STD`` (m/s; zero when not
walking) along the walking direction ``ψ = ψ_p − b + o`` (rad from north, clockwise), where
``ψ_p`` is the primary walking heading (gyro-propagated device heading + the PNS
device-to-walking offset), ``b`` the in-run heading bias (an integrated random walk: ``ḃ = d``,
``ḋ = w_d``) and ``o`` a constant correction of the alignment offset. Nominal states (N, E m
from the shared origin; b rad, d rad/s, o rad; A s, B m, C s) are integrated at the input rate;
the 8 **error states** (truth − estimate) ``x = [δN, δE, δb, δd, δo, δA, δB, δC]`` follow

    δṄ = δv·cos ψ − v·sin ψ·δψ,   δĖ = δv·sin ψ + v·cos ψ·δψ,   δψ = −δb + δo,
    δv = δA·MEAN + δB·FREQ + δC·STD,                                   (eq. 6.35–6.37)

with white driving noises: position ``q_pos_m2ps`` (m²/s, walking-direction and speed-model
noise), bias rate ``q_bias_rate_clean`` or ``q_bias_rate_interference`` (rad²/s³, the latter while
magnetic interference is detected: the heading is then gyro-only and drifts freely), offset
``q_offset`` (rad²/s), coefficients ``q_coef`` (per s). Φ ≈ I + F·Δt and ``Q = G·Q·Gᵀ·Δt`` per
propagation step (``step_s``, sub-steps summed over the input samples). After every update
the error estimate is fed back into the nominal states and reset to zero (closed loop). The
propagation and the updates are compiled (numba: :func:`_propagate_steps`,
:func:`_joseph_update`); :func:`run_hybrid` passes every step between two measurement samples
in one call (the same steps as :meth:`PedestrianHybridEkf.propagate` of the streaming filter).

Measurements per GPS epoch (Fig. 6.27), only when the epoch passes the quality monitor: position
(N, E: ``z = p_gps − p̂``, R = the fix's covariance, else ``(σ0·HDOP)²``, times ``r_scale``;
with correlated-error states see below), speed (``|v_gps| − v̂``, only when walking and moving)
and course (``wrap(χ_gps − ψ̂)``, when walking and faster than ``course_min_speed_mps``);
independently, at ``heading_rate_hz`` while the field is clean, the attitude-filter walking
heading ``ψ_a`` measures the bias: ``z = wrap(ψ_a − (ψ_p − b̂)) = −δb + n``. The in-filter rules
(NIS gate, coefficient variability) of :class:`estimators.hybrid.gps_quality.QualityRules` are
applied here.

Modes per epoch: 0 GPS (accepted fix while standing: the position is GPS-driven), 1 MEMS
standalone (no accepted fix), 2 hybrid (accepted fix while walking).

**Deviations from the thesis** (each documented setting restores the thesis's choice):

* ``gps_error_model="gauss_markov"`` (default; ``"white"`` = the thesis's 8-state filter with
  R = ``C·r_scale``). The thesis treats the fix error as white. Real (and simulated) fix
  position errors are correlated over tens of seconds and velocity errors over seconds, so a
  white model counts one slowly wandering error many times: it drags the heading-bias and
  coefficient states and makes the filter over-confident (NEES). Four states are appended: a
  *unit* first-order Gauss–Markov process per axis for the position error ``u = [u_N, u_E]``
  (``u̇ = −u/τ_p + w``, variance 1, ``τ_p = gps_error_tau_s``) and for the velocity error
  ``w = [w_N, w_E]`` (``τ_v = gps_vel_tau_s``). They are scaled at each epoch by what the
  receiver **reports**: the horizontal covariance ``C`` of the fix (``L·Lᵀ = C``; HDOP ×
  ``sigma0_pos_m`` without one) for the position, ``σ_v = max(sigma_speed_mps,
  vel_sigma_per_pos_sigma·√(½·trace C))`` for the velocity (the fix carries no velocity
  accuracy; its position accuracy tracks the same geometry and multipath), so a change of
  environment changes the error level without a transient. Position: ``z = p_gps − p̂ − L·û =
  δp + L·δu + n``, ``n ~ N(0, gps_white_fraction²·C·r_scale)``; speed and course add ``σ_v·[cos
  χ, sin χ]·δw`` and ``σ_v/|v|·[−sin χ, cos χ]·δw`` (χ the GPS course) with white parts
  ``gps_white_fraction·σ_v`` (course: ``/|v|``, plus ``sigma_course_extra_rad``). ``û, ŵ``
  are full states (not reset by the closed loop); without fixes they decay to 0 and their
  variance returns to 1, so the first fixes after an outage carry the full correlated error.
* a floor on the reported fix accuracy, ``min_fix_sigma_m`` (per axis, √(½·trace C)): the
  walker's position within a stride (body sway, the smooth model speed) is not modelled below
  it, so centimetre (RTK) fixes failed the NIS gate between strides (walk_0827's NAV-PVT, 1.4 cm:
  120 of 283 fixes rejected by the live hybrid); sub-metre receivers are not affected;
* the course extra σ (walking direction vs GPS velocity: body sway, the 2 s heading window)
  is 15° in the stage (thesis: unspecified).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numba
import numpy as np

from estimators.hybrid.gps_quality import Decision, GpsEpoch, QualityMonitor, QualityRules

N_STATES = 8  # the thesis's error states; + N_GM Gauss–Markov fix-error states (module doc)
I_GM = 8  # u_N, u_E (position), then w_N, w_E (velocity)
N_GM = 4
GPS_ERROR_MODELS = ("gauss_markov", "white")
MODE_GPS, MODE_MEMS, MODE_HYBRID = 0, 1, 2
_NO_SPEED = np.zeros(0)  # speed_given of _propagate_steps with free coefficients


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


@numba.njit(cache=True)
def _phi_rows(m, p0, p1, p23, gm_a, gm):
    """``m ← Φ·m`` in place for the transition of :func:`_propagate_steps`: Φ = I except row 0
    (``p0``: columns 2, 4, 5, 6, 7), row 1 (``p1``), Φ[2, 3] = ``p23`` and the Gauss–Markov
    diagonal ``gm_a`` (rows 8–11). Rows 0 and 1 read row 2 before it is changed."""
    n = m.shape[0]
    for j in range(n):
        r2, r4, r5, r6, r7 = m[2, j], m[4, j], m[5, j], m[6, j], m[7, j]
        m[0, j] += p0[0] * r2 + p0[1] * r4 + p0[2] * r5 + p0[3] * r6 + p0[4] * r7
        m[1, j] += p1[0] * r2 + p1[1] * r4 + p1[2] * r5 + p1[3] * r6 + p1[4] * r7
        m[2, j] += p23 * m[3, j]
        if gm:
            for i in range(N_GM):
                m[I_GM + i, j] *= gm_a[i]


@numba.njit(cache=True)
def _propagate_steps(bounds, i0, i1, dt, f, walking, psi_p, interference, speed_given,
                     coef_free, gm, q_pos, q_bias_clean, q_bias_interf, q_offset, q_coef,
                     tau_pos_s, tau_vel_s, pos, c, u, P, b, d, o, north, east, psi_out, v_out,
                     cov_out):
    """Propagation steps ``i0 … i1 − 1`` of the filter (module doc, eq. 6.35–6.37): step ``i``
    covers the input samples ``bounds[i] … bounds[i + 1] − 1``. Per sample: heading ``ψ =
    wrap(ψ_p − (b + d·τ) + o)`` (τ s since the step start), speed ``v`` (``f·c``, or
    ``speed_given`` with frozen coefficients; 0 when not walking), position += v·[cos ψ, sin ψ]·Δt.
    Per step: b += d·Δt, then ``P ← Φ·P·Φᵀ + Q`` with Φ = I + F·Δt and Q summed over the
    sub-steps; the Gauss–Markov states decay by exp(−Δt/τ). ``pos`` (N, E m), ``u``, ``P`` are
    updated in place; returns the new b (rad). Writes ``north``/``east`` (m) at each step start
    (index ``bounds[i]``) and after each sample (index + 1), ``psi_out`` (rad) and ``v_out``
    (m/s) per sample, ``cov_out[i]`` the N/E covariance (m²) at the step start."""
    p0 = np.zeros(5)
    p1 = np.zeros(5)
    gm_a = np.ones(N_GM)
    two_pi = 2.0 * np.pi
    for k in range(i0, i1):
        a0, a1 = bounds[k], bounds[k + 1]
        n0, e0 = pos[0], pos[1]
        north[a0], east[a0] = n0, e0
        cov_out[k, 0, 0], cov_out[k, 0, 1] = P[0, 0], P[0, 1]
        cov_out[k, 1, 0], cov_out[k, 1, 1] = P[1, 0], P[1, 1]
        cum_n = cum_e = cum_dt = 0.0
        vs = vc = moving = 0.0
        fc0 = np.zeros(3)  # Σ cos ψ·f·Δt, Σ sin ψ·f·Δt (walking samples)
        fs0 = np.zeros(3)
        interf = False
        for i in range(a0, a1):
            dti = dt[i]
            cum_dt += dti
            tau = cum_dt - dti
            psi = (psi_p[i] - (b + d * tau) + o + np.pi) % two_pi - np.pi
            if coef_free:
                v = f[i, 0] * c[0] + f[i, 1] * c[1] + f[i, 2] * c[2]
            else:
                v = speed_given[i]
            v = max(v, 0.0) if walking[i] and np.isfinite(v) else 0.0
            cs, sn = math.cos(psi), math.sin(psi)
            cum_n += v * cs * dti
            cum_e += v * sn * dti
            north[i + 1] = n0 + cum_n
            east[i + 1] = e0 + cum_e
            psi_out[i] = psi
            v_out[i] = v
            vs += v * sn * dti
            vc += v * cs * dti
            if walking[i]:
                moving += dti
                if coef_free:
                    for j in range(3):
                        fd = f[i, j] * dti
                        if np.isfinite(fd):
                            fc0[j] += cs * fd
                            fs0[j] += sn * fd
            interf = interf or interference[i]
        total = cum_dt
        pos[0], pos[1] = n0 + cum_n, e0 + cum_e
        b += d * total
        # Φ (module doc): δψ = −δb + δo
        p0[0], p0[1], p0[2], p0[3], p0[4] = vs, -vs, fc0[0], fc0[1], fc0[2]
        p1[0], p1[1], p1[2], p1[3], p1[4] = -vc, vc, fs0[0], fs0[1], fs0[2]
        if gm:
            gm_a[0] = gm_a[1] = math.exp(-total / tau_pos_s)
            gm_a[2] = gm_a[3] = math.exp(-total / tau_vel_s)
        _phi_rows(P, p0, p1, total, gm_a, gm)
        Pt = P.T.copy()
        _phi_rows(Pt, p0, p1, total, gm_a, gm)  # (Φ·P·Φᵀ)ᵀ = Φ·(Φ·P)ᵀ
        P[:, :] = Pt.T
        qd = q_bias_interf if interf else q_bias_clean
        P[0, 0] += q_pos * moving + 1e-6 * total
        P[1, 1] += q_pos * moving + 1e-6 * total
        P[2, 2] += qd * total**3 / 3.0
        P[2, 3] += qd * total**2 / 2.0
        P[3, 2] += qd * total**2 / 2.0
        P[3, 3] += qd * total
        P[4, 4] += q_offset * total
        if coef_free:
            for j in range(5, 8):
                P[j, j] += q_coef * total
        if gm:
            for j in range(N_GM):
                P[I_GM + j, I_GM + j] += 1.0 - gm_a[j] * gm_a[j]
                u[j] *= gm_a[j]
    return b


@numba.njit(cache=True)
def _inv_small(S):
    """Inverse of a small (m ≤ 4) matrix by Gauss–Jordan elimination with partial pivoting
    (plain loops: no LAPACK start-up in the compiled code)."""
    m = S.shape[0]
    A = S.copy()
    inv = np.eye(m)
    for c in range(m):
        p = c
        for r in range(c + 1, m):
            if abs(A[r, c]) > abs(A[p, c]):
                p = r
        if A[p, c] == 0.0:
            raise np.linalg.LinAlgError("Singular matrix")
        if p != c:
            for k in range(m):
                A[c, k], A[p, k] = A[p, k], A[c, k]
                inv[c, k], inv[p, k] = inv[p, k], inv[c, k]
        piv = A[c, c]
        for k in range(m):
            A[c, k] /= piv
            inv[c, k] /= piv
        for r in range(m):
            if r != c and A[r, c] != 0.0:
                g = A[r, c]
                for k in range(m):
                    A[r, k] -= g * A[c, k]
                    inv[r, k] -= g * inv[c, k]
    return inv


@numba.njit(cache=True)
def _innovation_cov(P, H, R):
    """``(P·Hᵀ, S = H·P·Hᵀ + R)``."""
    n, m = P.shape[0], H.shape[0]
    PHt = np.zeros((n, m))
    for i in range(n):
        for k in range(m):
            acc = 0.0
            for j in range(n):
                acc += P[i, j] * H[k, j]
            PHt[i, k] = acc
    S = R.copy()
    for a in range(m):
        for c in range(m):
            acc = 0.0
            for j in range(n):
                acc += H[a, j] * PHt[j, c]
            S[a, c] += acc
    return PHt, S


@numba.njit(cache=True)
def _nis(P, H, R, z):
    """Normalised innovation squared ``zᵀ·(H·P·Hᵀ + R)⁻¹·z``."""
    _PHt, S = _innovation_cov(P, H, R)
    Si = _inv_small(S)
    m = z.size
    acc = 0.0
    for a in range(m):
        for c in range(m):
            acc += z[a] * Si[a, c] * z[c]
    return acc


@numba.njit(cache=True)
def _joseph_update(P, H, z, R):
    """Kalman update of the error state: ``S = H·P·Hᵀ + R``, ``K = P·Hᵀ·S⁻¹``, ``x = K·z``,
    ``P ← (I − K·H)·P·(I − K·H)ᵀ + K·R·Kᵀ`` (Joseph form; ``P`` in place). Returns ``x``."""
    n, m = P.shape[0], H.shape[0]
    PHt, S = _innovation_cov(P, H, R)
    Si = _inv_small(S)
    K = np.zeros((n, m))
    for i in range(n):
        for c in range(m):
            acc = 0.0
            for a in range(m):
                acc += PHt[i, a] * Si[a, c]
            K[i, c] = acc
    x = np.zeros(n)
    IKH = np.eye(n)
    for i in range(n):
        for a in range(m):
            x[i] += K[i, a] * z[a]
            for j in range(n):
                IKH[i, j] -= K[i, a] * H[a, j]
    A = np.zeros((n, n))  # (I − K·H)·P
    for i in range(n):
        for k in range(n):
            g = IKH[i, k]
            if g != 0.0:
                for j in range(n):
                    A[i, j] += g * P[k, j]
    KR = np.zeros((n, m))
    for i in range(n):
        for c in range(m):
            acc = 0.0
            for a in range(m):
                acc += K[i, a] * R[a, c]
            KR[i, c] = acc
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += A[i, k] * IKH[j, k]
            for a in range(m):
                acc += KR[i, a] * K[j, a]
            P[i, j] = acc
    return x


@dataclass
class HybridSettings:
    step_s: float = 0.1
    q_pos_m2ps: float = 0.02
    q_bias_rate_clean: float = 1e-9
    q_bias_rate_interference: float = 2e-9
    q_offset: float = 1e-8
    q_coef: float = 1e-6
    sigma_init_pos_m: float = 10.0
    sigma_init_bias_rad: float = math.radians(10.0)
    sigma_init_bias_rate_radps: float = math.radians(0.1)
    sigma_init_offset_rad: float = math.radians(5.0)
    sigma_init_coef: tuple = (0.02, 0.02, 0.02)
    sigma0_pos_m: float = 3.0
    min_fix_sigma_m: float = 0.3
    r_scale: float = 1.0
    sigma_speed_mps: float = 0.2
    course_min_speed_mps: float = 0.6
    sigma_course_extra_rad: float = math.radians(15.0)
    sigma_heading_rad: float = math.radians(5.0)
    heading_rate_hz: float = 1.0
    use_speed: bool = True
    use_course: bool = True
    use_heading: bool = True
    gps_error_model: str = "gauss_markov"
    gps_error_tau_s: float = 30.0
    gps_white_fraction: float = 0.4
    vel_sigma_per_pos_sigma: float = 0.1
    gps_vel_tau_s: float = 5.0
    rules: QualityRules = field(default_factory=QualityRules)


@dataclass
class HybridInputs:
    """Per input sample (K): time s, PNS features MEAN (m/s²), FREQ (Hz), STD (m/s²), walking
    (bool), primary walking heading ψ_p (rad), aiding walking heading ψ_a (rad, NaN = none),
    field clean (bool: ψ_a usable), interference (bool: raises the bias driving noise); the
    initial coefficients (A, B, C) or None with ``speed_mps`` given instead (coefficient states
    frozen)."""

    t_s: np.ndarray
    mean_mps2: np.ndarray
    freq_hz: np.ndarray
    std_mps2: np.ndarray
    walking: np.ndarray
    psi_primary_rad: np.ndarray
    psi_aiding_rad: np.ndarray
    field_clean: np.ndarray
    interference: np.ndarray
    coefficients: np.ndarray | None
    speed_mps: np.ndarray | None = None


@dataclass
class HeadingSpeedState:
    """The heading and speed-model states of the filter at one time: heading bias ``b`` (rad),
    its rate ``d`` (rad/s), alignment-offset correction ``o`` (rad), coefficients (A s, B m,
    C s) and their 6 × 6 covariance in that order (b, d, o, A, B, C). A filter started with it
    (``run_hybrid(init_state=…)``) continues from them instead of its initial σ."""

    bias_rad: float
    bias_rate_radps: float
    offset_rad: float
    coefficients: np.ndarray
    cov: np.ndarray

    def time_reversed(self) -> HeadingSpeedState:
        """The same states for a filter running backward in time: ``b``, ``o`` and the
        coefficients are the same quantities, the bias rate changes sign."""
        sign = np.array([1.0, -1.0, 1.0, 1.0, 1.0, 1.0])
        return HeadingSpeedState(self.bias_rad, -self.bias_rate_radps, self.offset_rad,
                                 np.array(self.coefficients, float),
                                 np.asarray(self.cov, float) * np.outer(sign, sign))


@dataclass
class EpochRecord:
    t_ns: int
    index: int
    decision: Decision
    mode: int
    innovation_ne_m: np.ndarray
    nis: float
    innov_speed_mps: float
    innov_course_rad: float
    coefficients: np.ndarray
    bias_rad: float
    offset_rad: float


@dataclass
class HybridResult:
    """Batch output: N, E per input sample (m), heading ψ̂ (rad), speed (m/s); at every
    propagation step: index, 2×2 N/E covariance; per epoch :class:`EpochRecord`; heading-update
    times (index) and innovations (rad)."""

    north_m: np.ndarray
    east_m: np.ndarray
    psi_rad: np.ndarray
    speed_mps: np.ndarray
    step_index: np.ndarray
    cov_ne_m2: np.ndarray
    epochs: list
    heading_index: np.ndarray
    heading_innov_rad: np.ndarray
    final_state: HeadingSpeedState | None = None


class PedestrianHybridEkf:
    """Streaming filter: :meth:`propagate` over consecutive input samples, :meth:`gps_epoch` and
    :meth:`heading_update` at their sample; ``P`` (``n × n``: 8, or 12 with the Gauss–Markov
    fix-error states) and the nominal states are public."""

    def __init__(self, s: HybridSettings, pos_ne_m, coefficients=None, sigma_pos_m=None,
                 state: HeadingSpeedState | None = None):
        if s.gps_error_model not in GPS_ERROR_MODELS:
            raise ValueError(f"gps_error_model must be one of {GPS_ERROR_MODELS}, "
                             f"got {s.gps_error_model!r}")
        self.s = s
        self.gm = s.gps_error_model == "gauss_markov"
        self.n = N_STATES + (N_GM if self.gm else 0)
        self.pos = np.asarray(pos_ne_m, float).copy()
        self.b = 0.0
        self.d = 0.0
        self.o = 0.0
        self.u = np.zeros(N_GM)  # unit Gauss–Markov fix-error states (module doc)
        self.coef_free = coefficients is not None
        self.c = np.zeros(3) if coefficients is None else np.asarray(coefficients, float).copy()
        sp = s.sigma_init_pos_m if sigma_pos_m is None else sigma_pos_m
        sc = np.asarray(s.sigma_init_coef, float) if self.coef_free else np.zeros(3)
        sig = np.r_[sp, sp, s.sigma_init_bias_rad, s.sigma_init_bias_rate_radps,
                    s.sigma_init_offset_rad, sc, np.ones(self.n - N_STATES)]
        self.P = np.diag(sig**2)
        if state is not None:
            self.b, self.d, self.o = state.bias_rad, state.bias_rate_radps, state.offset_rad
            k = 8 if self.coef_free else 5
            if self.coef_free:
                self.c = np.asarray(state.coefficients, float).copy()
            self.P[2:k, 2:k] = np.asarray(state.cov, float)[:k - 2, :k - 2]
        self.monitor = QualityMonitor(s.rules)
        self.coef_hist_t: list[float] = []
        self.coef_hist: list[np.ndarray] = []
        self._coef_hist_sorted = True  # coef_hist_t non-decreasing (bisect in _coef_mean)
        self._coef_buf = np.empty((0, 3))  # coef_hist as rows (grown by doubling)
        self.nis_fail_since: float | None = None  # first of consecutive NIS rejections (s)
        self.nis_fail_innov: list[np.ndarray] = []  # their innovations (m)

    def state(self) -> HeadingSpeedState:
        """The current heading and speed-model states (:class:`HeadingSpeedState`)."""
        return HeadingSpeedState(self.b, self.d, self.o, self.c.copy(), self.P[2:8, 2:8].copy())

    # -- model --------------------------------------------------------------------------------
    def speed(self, f: np.ndarray, walking: np.ndarray, speed_given=None) -> np.ndarray:
        """Modelled speed (m/s) of feature rows ``f`` (K, 3)."""
        v = f @ self.c if self.coef_free else np.asarray(speed_given, float)
        v = np.where(walking & np.isfinite(v), np.maximum(v, 0.0), 0.0)
        return v

    def heading(self, psi_p, dt_from_now):
        return _wrap(psi_p - (self.b + self.d * dt_from_now) + self.o)

    def propagate(self, dt, f, walking, psi_p, interference, speed_given=None):
        """Advance over samples with durations ``dt`` (K,), features ``f`` (K, 3); returns the
        per-sample positions (K, 2) at the *end* of each sample, headings and speeds. One
        propagation step (eq. 6.35–6.37, :func:`_propagate_steps`)."""
        dt = np.ascontiguousarray(dt, float)
        k = dt.size
        north, east = np.empty(k + 1), np.empty(k + 1)
        psi, v = np.empty(k), np.empty(k)
        bounds = np.array([0, k], np.int64)
        self._steps(bounds, 0, 1, dt, np.ascontiguousarray(f, float).reshape(k, 3),
                    np.ascontiguousarray(walking, bool), np.ascontiguousarray(psi_p, float),
                    np.ascontiguousarray(interference, bool),
                    None if speed_given is None else np.ascontiguousarray(speed_given, float),
                    north, east, psi, v, np.empty((1, 2, 2)))
        return np.column_stack([north[1:], east[1:]]), psi, v

    def _steps(self, bounds, i0, i1, dt, f, walking, psi_p, interference, speed_given, north,
               east, psi_out, v_out, cov_out):
        """Propagation steps ``i0 … i1 − 1`` over samples ``bounds[i] … bounds[i + 1] − 1``
        (:func:`_propagate_steps`; contiguous arrays of the input samples)."""
        s = self.s
        if speed_given is None:
            if not self.coef_free:
                raise ValueError("speed_given is required without free coefficients")
            speed_given = _NO_SPEED  # not read with free coefficients
        for name in ("P", "pos", "u", "c"):  # the kernel needs contiguous float arrays
            a = getattr(self, name)
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                setattr(self, name, np.ascontiguousarray(a, np.float64))
        self.b = _propagate_steps(
            bounds, i0, i1, dt, f, walking, psi_p, interference, speed_given, self.coef_free,
            self.gm, s.q_pos_m2ps, s.q_bias_rate_clean, s.q_bias_rate_interference, s.q_offset,
            s.q_coef, s.gps_error_tau_s, s.gps_vel_tau_s, self.pos, self.c, self.u, self.P,
            float(self.b), float(self.d), float(self.o), north, east, psi_out, v_out, cov_out)

    def _apply(self, x):
        self.pos += x[:2]
        self.b += x[2]
        self.d += x[3]
        self.o += x[4]
        if self.coef_free:
            self.c += x[5:8]
        if self.gm:
            self.u += x[I_GM:I_GM + N_GM]

    def _update(self, z, H, R):
        """EKF update (Joseph form, :func:`_joseph_update`), then the closed-loop feedback."""
        self.P = np.ascontiguousarray(self.P, np.float64)
        x = _joseph_update(self.P, np.ascontiguousarray(H, np.float64),
                           np.ascontiguousarray(z, np.float64),
                           np.ascontiguousarray(R, np.float64))
        self._apply(x)

    # -- measurements -------------------------------------------------------------------------
    def heading_update(self, psi_p, psi_a) -> float:
        """Attitude-filter heading (rad): returns the innovation (rad)."""
        z = float(_wrap(psi_a - (psi_p - self.b)))
        H = np.zeros((1, self.n))
        H[0, 2] = -1.0
        self._update(np.array([z]), H, np.array([[self.s.sigma_heading_rad ** 2]]))
        return z

    def _coef_mean(self, t_s):
        """Mean coefficients of the updates in [t_s − coef_window_s, t_s) (None: none)."""
        r = self.s.rules
        ts = self.coef_hist_t
        if self._coef_hist_sorted:
            sel = self._coef_buf[bisect.bisect_left(ts, t_s - r.coef_window_s):
                                 bisect.bisect_left(ts, t_s)]
            return sel.mean(axis=0) if len(sel) else None
        sel = [c for tc, c in zip(ts, self.coef_hist, strict=True)
               if t_s - r.coef_window_s <= tc < t_s]
        return np.mean(sel, axis=0) if sel else None

    def _fixes_agree(self) -> bool:
        """The NIS-rejected fixes point the same way (the filter has drifted; wild fixes in
        random directions do not): ≥ 3 of them, RMS spread < the mean innovation's length."""
        z = np.asarray(self.nis_fail_innov)
        if len(z) < 3:
            return False
        mean = z.mean(axis=0)
        spread = math.sqrt(float(np.mean(np.sum((z - mean) ** 2, axis=1))))
        return spread < 1.0 * float(np.hypot(*mean))

    def position_model(self, ep: GpsEpoch):
        """(innovation N/E m, H (2 × n), R (2 × 2) m²) of a fix (module doc)."""
        s = self.s
        cov = ep.cov_ne_m2
        if not np.isfinite(cov).all() or cov[0, 0] <= 0:
            sig = s.sigma0_pos_m * (ep.hdop if np.isfinite(ep.hdop) else 1.0)
            cov = np.eye(2) * sig**2
        floor = s.min_fix_sigma_m ** 2
        if 0.5 * (cov[0, 0] + cov[1, 1]) < floor:  # an RTK-grade fix: scaled up to the floor
            cov = cov * (floor / max(0.5 * (cov[0, 0] + cov[1, 1]), 1e-12))
        H = np.zeros((2, self.n))
        H[0, 0] = H[1, 1] = 1.0
        innov = ep.pos_ne_m - self.pos
        if not self.gm:
            return innov, H, cov * s.r_scale
        # L·Lᵀ = ½(C + Cᵀ) + 1e-9·I (2 × 2 Cholesky)
        c00 = cov[0, 0] + 1e-9
        c10 = 0.5 * (cov[1, 0] + cov[0, 1])
        l00 = math.sqrt(c00)  # c00 > 0 (above)
        l10 = c10 / l00
        r11 = cov[1, 1] + 1e-9 - l10 * l10
        if not r11 > 0:  # not positive definite: LinAlgError, as from LAPACK
            raise np.linalg.LinAlgError("fix covariance is not positive definite")
        L = np.array([[l00, 0.0], [l10, math.sqrt(r11)]])
        H[:, I_GM:I_GM + 2] = L
        return innov - L @ self.u[:2], H, cov * (s.gps_white_fraction ** 2 * s.r_scale)

    def gps_epoch(self, ep: GpsEpoch, t_s: float, f_now, walking: bool, psi_p_now: float,
                  speed_now: float) -> EpochRecord:
        """One GPS epoch at input time ``t_s`` (s): quality monitor, then the joint update."""
        s, r, n = self.s, self.s.rules, self.n
        dec = self.monitor.screen(ep, walking)
        innov, H, R_pos = self.position_model(ep)
        innov_raw = innov.copy()
        self.P = np.ascontiguousarray(self.P, np.float64)
        nis = _nis(self.P, H, np.ascontiguousarray(R_pos, np.float64),
                   np.ascontiguousarray(innov, np.float64))
        psi_now = (psi_p_now - self.b + self.o + math.pi) % (2.0 * math.pi) - math.pi  # ψ̂
        v_now = float(f_now @ self.c) if self.coef_free else speed_now
        rec = EpochRecord(ep.t_ns, -1, dec, MODE_MEMS, innov, nis, float("nan"), float("nan"),
                          self.c.copy(), self.b, self.o)
        if dec.accepted and r.nis and nis > r.nis_gate:
            if self.nis_fail_since is None:
                self.nis_fail_since, self.nis_fail_innov = t_s, []
            self.nis_fail_innov.append(innov_raw)
            if r.nis_recovery_s > 0 and t_s - self.nis_fail_since >= r.nis_recovery_s and \
                    self._fixes_agree():
                # recovery (gps_quality module doc): inflate the position covariance
                self.P[:2, :2] += np.diag(innov_raw**2)
                innov, H, R_pos = self.position_model(ep)
                dec.reasons.append(f"NIS {nis:.1f} > {r.nis_gate:.1f} for "
                                   f"{t_s - self.nis_fail_since:.0f} s: position covariance "
                                   "inflated, fix used")
                self.nis_fail_since, self.nis_fail_innov = None, []
            else:
                dec.accepted = False
                dec.reasons.append(f"NIS {nis:.1f} > {r.nis_gate:.1f}")
        elif dec.accepted:
            self.nis_fail_since, self.nis_fail_innov = None, []
        if not dec.accepted:
            return rec
        rows, zs, rs = [H], list(innov), [R_pos]
        sig_pos = math.sqrt(0.5 * (R_pos[0, 0] + R_pos[1, 1]) / (
            s.gps_white_fraction ** 2 * s.r_scale if self.gm else s.r_scale))
        sig_v = max(s.sigma_speed_mps, s.vel_sigma_per_pos_sigma * sig_pos)
        gspeed = ep.speed_mps
        chi = math.atan2(ep.vel_ne_mps[1], ep.vel_ne_mps[0]) if np.isfinite(gspeed) else 0.0
        # velocity error: GM part σ_v·w (states) + white part (gps_white_fraction·σ_v)
        sig_vw = s.gps_white_fraction * sig_v if self.gm else sig_v
        iw = slice(I_GM + 2, I_GM + 4)
        moving = walking and np.isfinite(gspeed) and gspeed > r.moving_speed_mps * 0.5
        if s.use_speed and moving and self.coef_free:
            h = np.zeros((1, n))
            h[0, 5:8] = f_now
            if self.gm:
                h[0, iw] = sig_v * np.array([math.cos(chi), math.sin(chi)])
            rows.append(h)
            rec.innov_speed_mps = gspeed - v_now
            zs.append(rec.innov_speed_mps - (float(h[0, iw] @ self.u[2:]) if self.gm else 0.0))
            rs.append(np.array([[sig_vw ** 2]]))
        if s.use_course and walking and np.isfinite(gspeed) and gspeed > s.course_min_speed_mps:
            h = np.zeros((1, n))
            h[0, 2], h[0, 4] = -1.0, 1.0
            if self.gm:
                h[0, iw] = sig_v / gspeed * np.array([-math.sin(chi), math.cos(chi)])
            rows.append(h)
            rec.innov_course_rad = float(_wrap(chi - psi_now))
            zs.append(rec.innov_course_rad - (float(h[0, iw] @ self.u[2:]) if self.gm else 0.0))
            rs.append(np.array([[(sig_vw / gspeed) ** 2 + s.sigma_course_extra_rad ** 2]]))
        Hs = np.vstack(rows)
        m_all = Hs.shape[0]
        R = np.zeros((m_all, m_all))
        k = 0
        for block in rs:
            m = block.shape[0]
            R[k:k + m, k:k + m] = block
            k += m
        saved = (self.P.copy(), self.pos.copy(), self.b, self.d, self.o, self.c.copy(),
                 self.u.copy())
        self._update(np.asarray(zs, float), Hs, R)
        if r.coefficients and self.coef_free and walking:
            mean_c = self._coef_mean(t_s)
            if mean_c is not None:
                jump = float(f_now @ self.c - f_now @ mean_c)
                if abs(jump) > r.coef_jump_mps:
                    self.P, self.pos, self.b, self.d, self.o, self.c, self.u = saved
                    self.c = mean_c.copy()
                    dec.accepted = False
                    dec.reasons.append(f"speed coefficients jump {jump:+.2f} m/s "
                                       f"(> {r.coef_jump_mps:g}): previous minute's mean used")
                    rec.coefficients = self.c.copy()
                    return rec
        if self.coef_hist_t and t_s < self.coef_hist_t[-1]:
            self._coef_hist_sorted = False  # out-of-order streaming input: _coef_mean scans
        self.coef_hist_t.append(t_s)
        self.coef_hist.append(self.c.copy())
        k = len(self.coef_hist)
        if k > len(self._coef_buf):
            self._coef_buf = np.concatenate([self._coef_buf, np.empty((max(64, k), 3))])
        self._coef_buf[k - 1] = self.c
        rec.mode = MODE_HYBRID if walking else MODE_GPS
        rec.coefficients = self.c.copy()
        rec.bias_rad, rec.offset_rad = self.b, self.o
        return rec


def unaligned_record(ep: GpsEpoch, index: int, decision: Decision, coefficients) -> EpochRecord:
    """The record of a fix screened out before the filter is aligned: MEMS mode, no innovation,
    the initial coefficients (zeros when the speed is given)."""
    coef = np.asarray(coefficients if coefficients is not None else np.zeros(3), float)
    nan = float("nan")
    return EpochRecord(ep.t_ns, index, decision, MODE_MEMS, np.full(2, nan), nan, nan, nan, coef,
                       0.0, 0.0)


def alignment_sigma_m(ep: GpsEpoch, s: HybridSettings) -> float:
    """Initial position σ per axis (m) when the filter aligns on fix ``ep``: from its covariance,
    else ``sigma0_pos_m`` × HDOP (HDOP 1 when not reported)."""
    if np.isfinite(ep.cov_ne_m2).all():
        return math.sqrt(max(ep.cov_ne_m2[0, 0], 1e-6))
    return s.sigma0_pos_m * (max(ep.hdop, 1.0) if np.isfinite(ep.hdop) else 1.0)


def run_hybrid(inp: HybridInputs, s: HybridSettings, epochs: list[GpsEpoch], t0_ns: int,
               init_pos_ne_m=None, init_state: HeadingSpeedState | None = None) -> HybridResult:
    """Batch run over the input samples (``t_s`` from ``t0_ns``). ``init_pos_ne_m``: start
    position (m; e.g. the PNS start) with σ ``sigma_init_pos_m``; None = start at the first
    epoch that passes the pre-filter rules (NaN positions before). Propagation steps start every
    ``step_s``, at every epoch's sample and every heading-aiding sample; the steps between two
    measurement samples run in one :func:`_propagate_steps` call (the same steps as
    :meth:`PedestrianHybridEkf.propagate`). ``init_state``: heading and speed-model states to
    start from (e.g. another run's ``final_state``); the result's ``final_state`` holds them
    at the last sample."""
    t = np.asarray(inp.t_s, float)
    K = t.size
    f = np.column_stack([inp.mean_mps2, inp.freq_hz, inp.std_mps2])
    f = np.ascontiguousarray(np.where(np.isfinite(f), f, 0.0))
    walking = np.ascontiguousarray(inp.walking, bool)
    psi_p = np.ascontiguousarray(inp.psi_primary_rad, float)
    interference = np.ascontiguousarray(inp.interference, bool)
    speed_given = None if inp.speed_mps is None else np.ascontiguousarray(inp.speed_mps, float)
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if K > 1 else 0.0))
    ep_t = np.array([(e.t_ns - t0_ns) / 1e9 for e in epochs])
    ep_idx = np.clip(np.searchsorted(t, ep_t), 0, K - 1) if len(epochs) else np.zeros(0, int)
    n_step = max(1, int(round(s.step_s / max(float(np.median(dt)), 1e-6))))
    h_step = max(1, int(round(1.0 / s.heading_rate_hz / max(float(np.median(dt)), 1e-6))))
    heading_marks = np.arange(0, K, h_step)
    events = np.unique(np.concatenate([np.arange(0, K, n_step), ep_idx, heading_marks]))
    bounds = np.append(events, K).astype(np.int64)
    # samples with a measurement: a GPS epoch, or heading aiding (clean field)
    clean = np.asarray(inp.field_clean, bool) & np.isfinite(inp.psi_aiding_rad)
    heading_at = np.zeros(K, bool)
    if s.use_heading:
        heading_at[heading_marks] = clean[heading_marks]
    meas = np.zeros(K, bool)
    meas[ep_idx] = True
    meas |= heading_at
    starts = np.flatnonzero(meas[events])  # event indices that open a run of steps
    runs = np.append(np.union1d(starts, [0]), events.size)
    north = np.full(K + 1, np.nan)  # + 1: the end of the last step
    east = np.full(K + 1, np.nan)
    psi_out = np.full(K, np.nan)
    v_out = np.zeros(K)
    cov_out = np.zeros((events.size, 2, 2))
    stepped = np.zeros(events.size, bool)
    ekf = None
    if init_pos_ne_m is not None and np.isfinite(init_pos_ne_m).all():
        ekf = PedestrianHybridEkf(s, init_pos_ne_m, inp.coefficients, state=init_state)
    by_index: dict[int, list[int]] = {}
    for j, k in enumerate(ep_idx.tolist()):
        by_index.setdefault(k, []).append(j)
    records, h_idx, h_innov = [], [], []
    for i0, i1 in zip(runs[:-1].tolist(), runs[1:].tolist(), strict=True):
        a = int(events[i0])
        # measurements at sample a (before propagating from it)
        for j in by_index.get(a, []):
            ep = epochs[j]
            if ekf is None:
                dec = QualityMonitor(s.rules).screen(ep, bool(walking[a]))
                if not dec.accepted:
                    records.append(unaligned_record(ep, a, dec, inp.coefficients))
                    continue
                ekf = PedestrianHybridEkf(s, ep.pos_ne_m, inp.coefficients,
                                          alignment_sigma_m(ep, s), init_state)
            sp = speed_given[a] if speed_given is not None else 0.0
            rec = ekf.gps_epoch(ep, float(t[a]), f[a], bool(walking[a]), float(psi_p[a]),
                                float(sp))
            rec.index = a
            records.append(rec)
        if ekf is None:
            continue
        if heading_at[a]:
            h_innov.append(ekf.heading_update(float(psi_p[a]), float(inp.psi_aiding_rad[a])))
            h_idx.append(a)
        ekf._steps(bounds, i0, i1, dt, f, walking, psi_p, interference, speed_given, north,
                   east, psi_out, v_out, cov_out)
        stepped[i0:i1] = True
    return HybridResult(north[:K], east[:K], psi_out, v_out, events[stepped].astype(int),
                        cov_out[stepped], records, np.asarray(h_idx, int), np.asarray(h_innov),
                        None if ekf is None else ekf.state())
