"""Magnetometer calibration and interference detection (thesis §4.2, eq. 4.7, Fig. 4.14/4.15).

- :func:`fit_horizontal_ellipse`: the thesis's calibration — during a 360° turn the levelled
  (H_x, H_y) trace an axis-aligned ellipse; offsets (hard iron) and scale factors (soft iron)
  turn it into a circle of radius H_h.
- :func:`fit_ellipsoid`: the 3-D generalisation (general quadric least squares): hard-iron offset
  and a symmetric soft-iron correction ``W`` with ``m_cal = W·(m − offset)`` on a sphere of radius
  the reference total intensity.
- :func:`fit_hard_iron_with_attitude`: hard iron from any calibration turn when an attitude
  estimate (levelling + gyro) is available — works in a pocket, where one rotation axis leaves the
  ellipsoid unconstrained;
- :func:`fit_iron_with_tilt`: hard and soft iron from the field's strength and dip with a tilt
  estimate only, over a whole walk whose device changes tilt (heading errors do not enter);
- :func:`detect_interference`: per-sample flags and intervals from the field magnitude and the dip
  angle against the reference (the same compiled detector the attitude filter runs per sample).

Field in tesla, FRD body frame. The reference field (total intensity, dip) is an INPUT.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from estimators.frames import quat_conjugate, quat_rotate

__all__ = [
    "EllipsoidCalibration",
    "HorizontalCalibration",
    "InterferenceDetection",
    "AttitudeAidedCalibration",
    "apply_ellipsoid",
    "apply_horizontal",
    "detect_interference",
    "fit_ellipsoid",
    "fit_hard_iron_with_attitude",
    "fit_iron_with_tilt",
    "fit_horizontal_ellipse",
    "flags_to_intervals",
]


class HorizontalCalibration(NamedTuple):
    """Horizontal (eq. 4.7) calibration: ``H_cal = scale·(H − offset)`` per levelled axis."""

    offset_xy_T: np.ndarray
    scale_xy: np.ndarray
    radius_T: float
    residual_rms_T: float


class EllipsoidCalibration(NamedTuple):
    """3-D calibration: ``m_cal = soft_iron_correction @ (m − hard_iron_frd_T)``."""

    hard_iron_frd_T: np.ndarray
    soft_iron_correction: np.ndarray
    field_norm_T: float
    residual_rms_T: float


def fit_horizontal_ellipse(
    h_x_T, h_y_T, horizontal_field_T: float | None = None
) -> HorizontalCalibration:
    """Axis-aligned ellipse fit of levelled horizontal field samples (thesis eq. 4.7).

    Solves ``A·x² + B·y² + C·x + D·y = 1`` by least squares; centre ``(−C/2A, −D/2B)``, semi-axes
    ``a, b``; ``scale = H_h/(a, b)`` where ``H_h`` is ``horizontal_field_T`` (reference) or, if
    None, the mean semi-axis (the circle's radius is then only known up to that choice).
    """
    x = np.asarray(h_x_T, dtype=float).ravel()
    y = np.asarray(h_y_T, dtype=float).ravel()
    s = max(np.std(x), np.std(y), 1e-30)  # condition the normal equations
    xs, ys = x / s, y / s
    design = np.column_stack([xs * xs, ys * ys, xs, ys])
    coef, *_ = np.linalg.lstsq(design, np.ones_like(xs), rcond=None)
    a_c, b_c, c_c, d_c = coef
    if a_c <= 0 or b_c <= 0:
        raise ValueError("horizontal ellipse fit failed: the samples do not trace an ellipse")
    x0, y0 = -c_c / (2 * a_c), -d_c / (2 * b_c)
    g = 1.0 + a_c * x0 * x0 + b_c * y0 * y0
    semi = np.array([math.sqrt(g / a_c), math.sqrt(g / b_c)]) * s
    radius = float(horizontal_field_T) if horizontal_field_T else float(semi.mean())
    offset = np.array([x0, y0]) * s
    scale = radius / semi
    cal = HorizontalCalibration(offset, scale, radius, 0.0)
    r = np.hypot(*apply_horizontal(x, y, cal))
    return cal._replace(residual_rms_T=float(np.sqrt(np.mean((r - radius) ** 2))))


def apply_horizontal(h_x_T, h_y_T, cal: HorizontalCalibration):
    """Apply a horizontal calibration: returns the corrected ``(H_x, H_y)``."""
    return (
        cal.scale_xy[0] * (np.asarray(h_x_T) - cal.offset_xy_T[0]),
        cal.scale_xy[1] * (np.asarray(h_y_T) - cal.offset_xy_T[1]),
    )


def fit_ellipsoid(mag_frd_T, field_norm_T: float | None = None) -> EllipsoidCalibration:
    """General 3-D ellipsoid fit (hard + soft iron) by linear least squares.

    Fits ``mᵀA m + bᵀm = 1`` (9 parameters); offset ``c = −A⁻¹b/2``; the symmetric correction
    ``W = r·sqrtm(A/(1 + cᵀAc))`` maps the ellipsoid onto a sphere of radius ``r`` =
    ``field_norm_T`` (reference total intensity) or, if None, the mean calibrated radius.
    Needs samples spread over many orientations (a horizontal turn alone does not constrain the
    vertical axis: use :func:`fit_horizontal_ellipse` then). Raises ValueError when the quadric
    is not an ellipsoid.
    """
    m = np.asarray(mag_frd_T, dtype=float).reshape(-1, 3)
    s = float(np.max(np.std(m, axis=0)))
    s = s if s > 0 else 1.0
    mc = m / s
    x, y, z = mc[:, 0], mc[:, 1], mc[:, 2]
    design = np.column_stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, x, y, z])
    v, *_ = np.linalg.lstsq(design, np.ones_like(x), rcond=None)
    a_mat = np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])
    b_vec = v[6:9]
    try:
        centre = -0.5 * np.linalg.solve(a_mat, b_vec)
    except np.linalg.LinAlgError as exc:
        raise ValueError("ellipsoid fit failed: singular quadric") from exc
    k = 1.0 + centre @ a_mat @ centre
    m_mat = a_mat / k
    evals, evecs = np.linalg.eigh(m_mat)
    if np.any(evals <= 0):
        raise ValueError("ellipsoid fit failed: samples do not constrain an ellipsoid")
    w_unit = evecs @ np.diag(np.sqrt(evals)) @ evecs.T  # maps onto the unit sphere (scaled units)
    offset = centre * s
    unit = (m - offset) @ (w_unit / s).T
    radius = float(field_norm_T) if field_norm_T else float(np.mean(np.linalg.norm(unit, axis=1)))
    corr = radius * w_unit / s
    cal = EllipsoidCalibration(offset, corr, radius, 0.0)
    resid = np.linalg.norm(apply_ellipsoid(m, cal), axis=1) - radius
    return cal._replace(residual_rms_T=float(np.sqrt(np.mean(resid**2))))


class AttitudeAidedCalibration(NamedTuple):
    """Hard iron from an attitude-aided fit; ``field_azimuth_rad`` is the azimuth of the
    horizontal field in the attitude's NED frame (its heading error w.r.t. magnetic north)."""

    hard_iron_frd_T: np.ndarray
    field_azimuth_rad: float
    residual_rms_T: float
    soft_iron_correction: np.ndarray
    """``W`` with ``m_cal = W·(m − hard_iron)`` (identity unless ``soft_iron=True``)."""

    def as_ellipsoid(self, field_norm_T: float) -> EllipsoidCalibration:
        """The same calibration as an :class:`EllipsoidCalibration`."""
        return EllipsoidCalibration(self.hard_iron_frd_T, self.soft_iron_correction,
                                    field_norm_T, self.residual_rms_T)


def fit_hard_iron_with_attitude(
    mag_frd_T,
    quat_wxyz,
    reference_field_T: float,
    reference_dip_deg: float,
    soft_iron: bool = False,
    soft_iron_prior_sigma: float = 0.05,
    scale_free: bool = False,
    level: bool = False,
) -> AttitudeAidedCalibration:
    """Hard-iron calibration aided by an attitude estimate (our generalisation of eq. 4.7 to a
    device in any attitude, e.g. in a pocket during the calibration turn).

    Model ``m_k = R_kᵀ·c + h`` with ``R_k`` the body→NED rotation of the attitude estimate (its
    heading may be off by a constant: ``c`` is the field in the attitude's NED frame),
    ``c_down = |B|·sin(dip)`` known: linear least squares for ``(c_N, c_E, h)``. A turn about the
    vertical suffices (the 3-D ellipsoid fit cannot use it: one rotation axis does not constrain
    an ellipsoid). With ``soft_iron`` a second linear stage fits ``m_k = S·v_k + h`` with
    ``v_k = R_kᵀ·c`` (``c`` from the first stage) for the 3×3 soft iron ``S``, regularised
    towards identity with a prior σ ``soft_iron_prior_sigma`` per element (a single rotation
    axis leaves part of ``S`` unobservable; the prior keeps it at identity there).

    ``scale_free``: the field's strength is unknown (a car body attenuates it by 10–20 %; only its
    dip is known): ``c_down = |c_NE|·tan(dip)`` from the fitted horizontal part (iterated), and
    the soft iron is fitted relative to that field, its prior identity. Otherwise ``c_down`` is
    the reference's, and a uniform attenuation would tilt the calibrated field (measured on a car:
    dip 65° instead of 59°, heading biased by 2–4°).

    ``level``: the device stays nearly level (a car): the body-down component of ``v`` is then
    nearly constant, so the soft iron's third column cannot be told from the hard iron; it is
    held at identity (fitted, it traded 0.13 of the field against 6 µT of hard iron on a car).
    """
    m = np.asarray(mag_frd_T, dtype=float).reshape(-1, 3)
    q = np.asarray(quat_wxyz, dtype=float).reshape(-1, 4)
    _rot = quat_rotate
    q_inv = quat_conjugate(q)
    n = m.shape[0]
    e_n = _rot(q_inv, np.tile([1.0, 0.0, 0.0], (n, 1)))  # R_kᵀ columns in body axes
    e_e = _rot(q_inv, np.tile([0.0, 1.0, 0.0], (n, 1)))
    e_d = _rot(q_inv, np.tile([0.0, 0.0, 1.0], (n, 1)))
    c_down = reference_field_T * math.sin(math.radians(reference_dip_deg))
    rhs = (m - c_down * e_d).ravel()
    design = np.zeros((3 * n, 5))
    design[:, 0] = e_n.ravel()
    design[:, 1] = e_e.ravel()
    for axis in range(3):
        design[axis::3, 2 + axis] = 1.0
    sol, *_ = np.linalg.lstsq(design, rhs, rcond=None)
    for _ in range(8 if scale_free else 0):  # c_down follows the fitted horizontal strength
        c_down = math.hypot(sol[0], sol[1]) * math.tan(math.radians(reference_dip_deg))
        rhs = (m - c_down * e_d).ravel()
        sol, *_ = np.linalg.lstsq(design, rhs, rcond=None)
    resid = rhs - design @ sol
    hard = sol[2:5].copy()
    correction = np.eye(3)
    if soft_iron:
        c = np.array([sol[0], sol[1], c_down])
        field = float(np.linalg.norm(c)) if scale_free else reference_field_T
        v = (c[0] * e_n + c[1] * e_e + c[2] * e_d) / field  # unit-ish, body axes
        mn = m / field
        # σ of the residual in units of |B|: the aiding attitude (≈ 1°) dominates the noise
        w_prior = (0.02 / soft_iron_prior_sigma) ** 2
        a = np.column_stack([v, np.ones(n)])
        reg = np.diag([w_prior, w_prior, w_prior, 0.0])
        s_mat = np.eye(3)
        free = [0, 1, 3] if level else [0, 1, 2, 3]  # columns of a fitted (S row, h)
        for axis in range(3):
            # m[:, axis] = S[axis]·v + h[axis], prior S[axis] ≈ e_axis
            prior = np.zeros(4)
            prior[axis] = 1.0
            y = mn[:, axis] - (v[:, 2] * prior[2] if level else 0.0)
            af, rf = a[:, free], reg[np.ix_(free, free)]
            row = prior.copy()
            row[free] = np.linalg.solve(af.T @ af + rf, af.T @ y + rf @ prior[free])
            s_mat[axis] = row[:3]
            hard[axis] = row[3] * field
        correction = np.linalg.inv(s_mat)
        resid = (m - v @ s_mat.T - hard).ravel()
    return AttitudeAidedCalibration(
        hard_iron_frd_T=hard,
        field_azimuth_rad=float(math.atan2(sol[1], sol[0])),
        residual_rms_T=float(np.sqrt(np.mean(resid**2))),
        soft_iron_correction=correction,
    )


def fit_iron_with_tilt(
    mag_frd_T,
    down_frd,
    reference_field_T: float,
    reference_dip_deg: float,
    hard_iron0_frd_T=None,
    soft_iron0=None,
    prior_sigma: float = 0.1,
    noise_sigma: float = 0.01,
    robust_k: float = 2.0,
    passes: int = 4,
) -> EllipsoidCalibration:
    """Hard + symmetric soft iron from the field's strength and dip alone, aided by the tilt
    (our addition; heading-free, so a heading error or a rotation-only disturbance of the aiding
    attitude does not enter).

    With ``b_k = W·(m_k − h)`` and ``d_k`` the body-frame down unit vector of the tilt estimate,
    the residuals are ``|b_k|/|B| − 1`` and ``b_k·d_k/|B| − sin(dip)`` (units of the field, σ
    ``noise_sigma``: 0.5° of tilt error ≈ 0.009). Gauss–Newton (``scipy.optimize.least_squares``)
    over the 9 parameters, ``passes`` times re-weighted (Cauchy weights ``1/(1 + (r/kσ)²)``,
    ``k`` = ``robust_k``: magnitude/dip disturbances drop out), with a quadratic prior towards
    (``hard_iron0_frd_T``, ``soft_iron0``) of σ ``prior_sigma`` (relative; the hard iron's in
    units of ``|B|``) that holds what the device's orientations leave unobserved. A symmetric
    ``W`` removes the rotation that neither residual sees. Needs the device in several tilts (a
    phone moved between hand, pocket and ear); a level turn observes only the horizontal iron,
    and a thigh pocket's swing and turns leave an ellipsoid axis nearly free, along which the
    fit can still run away (simulated pocket walks: a singular value of ``W`` down to 0.1) —
    check the result's plausibility. ``residual_rms_T``: RMS of the magnitude residual (T).
    """
    from scipy.optimize import least_squares

    m = np.asarray(mag_frd_T, dtype=float).reshape(-1, 3)
    d = np.asarray(down_frd, dtype=float).reshape(-1, 3)
    ok = np.isfinite(m).all(axis=1) & np.isfinite(d).all(axis=1)
    m, d = m[ok], d[ok] / np.linalg.norm(d[ok], axis=1, keepdims=True)
    n = m.shape[0]
    if n < 20:
        raise ValueError("tilt-aided iron fit: fewer than 20 samples")
    field = float(reference_field_T)
    sin_dip = math.sin(math.radians(reference_dip_deg))
    h0 = np.zeros(3) if hard_iron0_frd_T is None else np.asarray(hard_iron0_frd_T, float)
    w0 = np.eye(3) if soft_iron0 is None else np.asarray(soft_iron0, float)
    iu = np.triu_indices(3)
    x0 = np.concatenate([h0 / field, (0.5 * (w0 + w0.T))[iu]])
    mn = m / field
    pairs = list(zip(*iu, strict=True))

    def unpack(x):
        w = np.zeros((3, 3))
        w[iu] = x[3:]
        return x[:3], w + np.triu(w, 1).T

    def data_residuals(x):
        h, w = unpack(x)
        b = (mn - h) @ w.T
        return np.concatenate([np.linalg.norm(b, axis=1) - 1.0,
                               np.einsum("ij,ij->i", b, d) - sin_dip])

    def data_jacobian(x):
        h, w = unpack(x)
        u = mn - h
        b = u @ w.T
        nb = np.linalg.norm(b, axis=1, keepdims=True)
        jac = np.zeros((2 * n, x.size))
        jac[:n, :3] = -(b / nb) @ w
        jac[n:, :3] = -d @ w
        for col, (i, j) in enumerate(pairs, start=3):  # ∂b/∂W_ij of a symmetric W
            db = np.zeros_like(b)
            db[:, i] += u[:, j]
            if i != j:
                db[:, j] += u[:, i]
            jac[:n, col] = np.einsum("ij,ij->i", b, db) / nb[:, 0]
            jac[n:, col] = np.einsum("ij,ij->i", d, db)
        return jac

    x = x0.copy()
    weight = np.ones(2 * n)
    for _ in range(passes):
        sw = np.sqrt(weight) / noise_sigma

        def residuals(x, sw=sw):
            return np.concatenate([sw * data_residuals(x), (x - x0) / prior_sigma])

        def jacobian(x, sw=sw):
            return np.vstack([sw[:, None] * data_jacobian(x), np.eye(x.size) / prior_sigma])

        sol = least_squares(residuals, x, jac=jacobian, x_scale=0.05)
        x = sol.x
        r = np.abs(data_residuals(x)) / noise_sigma
        weight = 1.0 / (1.0 + (r / robust_k) ** 2)
    h, w = unpack(x)
    if not sol.success or np.any(np.linalg.eigvalsh(w) <= 0):
        raise ValueError("tilt-aided iron fit did not converge to a positive-definite soft iron")
    resid = np.linalg.norm((m - h * field) @ w.T, axis=1) - field
    return EllipsoidCalibration(h * field, w, field, float(np.sqrt(np.mean(resid**2))))


def apply_ellipsoid(mag_frd_T, cal: EllipsoidCalibration) -> np.ndarray:
    """Apply a 3-D calibration: ``W·(m − offset)`` (..., 3)."""
    m = np.asarray(mag_frd_T, dtype=float)
    return (m - cal.hard_iron_frd_T) @ cal.soft_iron_correction.T


# --------------------------------------------------------------------------------------------
# interference detection (shared compiled kernel)
# --------------------------------------------------------------------------------------------
DETECTOR_STATE_SIZE = 5  # ratio_smooth, dip_smooth_rad, flag, clean_time_s, initialised


@numba.njit(cache=True)
def interference_step(
    state, dt_s, field_ratio, dip_rad, ref_dip_rad, ratio_tol, dip_tol_rad, tau_s, release_s
):
    """One step of the magnitude/dip interference detector; returns the flag.

    ``field_ratio = |m|/|B_ref|`` and ``dip_rad`` (from the attitude estimate) are smoothed by a
    first-order low-pass of time constant ``tau_s``; the flag rises when ``|ratio − 1| > ratio_tol``
    or ``|dip − dip_ref| > dip_tol_rad`` and falls after both have stayed below 70 % of their
    tolerance for ``release_s`` (hysteresis against chattering at the edges).
    """
    if state[4] == 0.0:
        state[0] = field_ratio
        state[1] = dip_rad
        state[4] = 1.0
    else:
        alpha = dt_s / (tau_s + dt_s)
        state[0] += alpha * (field_ratio - state[0])
        state[1] += alpha * (dip_rad - state[1])
    dev_ratio = abs(state[0] - 1.0)
    dev_dip = abs(state[1] - ref_dip_rad)
    if dev_ratio > ratio_tol or dev_dip > dip_tol_rad:
        state[2] = 1.0
        state[3] = 0.0
    elif state[2] != 0.0:
        if dev_ratio < 0.7 * ratio_tol and dev_dip < 0.7 * dip_tol_rad:
            state[3] += dt_s
            if state[3] >= release_s:
                state[2] = 0.0
                state[3] = 0.0
        else:
            state[3] = 0.0
    return state[2] != 0.0


@numba.njit(cache=True)
def _detect_batch(dt, ratio, dip, ref_dip, ratio_tol, dip_tol, tau, release):
    state = np.zeros(DETECTOR_STATE_SIZE)
    out = np.empty(ratio.size, dtype=np.bool_)
    for k in range(ratio.size):
        out[k] = interference_step(
            state, dt[k], ratio[k], dip[k], ref_dip, ratio_tol, dip_tol, tau, release
        )
    return out


class InterferenceDetection(NamedTuple):
    """Per-sample interference flags, the tested quantities and the flagged intervals (s)."""

    flags: np.ndarray
    field_ratio: np.ndarray
    dip_deg: np.ndarray
    intervals_s: list[tuple[float, float]]


def field_dip_rad(mag_frd, quat_wxyz) -> np.ndarray:
    """Dip (inclination) angle of the field rotated into NED, positive down (rad)."""
    m_ned = quat_rotate(quat_wxyz, mag_frd)
    return np.arctan2(m_ned[..., 2], np.hypot(m_ned[..., 0], m_ned[..., 1]))


def detect_interference(
    t_s,
    mag_frd_T,
    quat_wxyz,
    reference_field_T: float,
    reference_dip_deg: float,
    ratio_tol: float = 0.03,
    dip_tol_deg: float = 5.0,
    smoothing_s: float = 0.2,
    release_s: float = 0.5,
) -> InterferenceDetection:
    """Interference detection against the reference field (thesis §4.2, Fig. 4.15).

    ``mag_frd_T`` calibrated field (N, 3), ``quat_wxyz`` the attitude estimate (N, 4) used for the
    dip. Defaults (same as the attitude filter's): 3 % of the total intensity (15× the 0.2 %
    sensor noise) and 5° of dip (≈ 3× the tilt error of the inclination filter in motion).
    """
    t = np.asarray(t_s, dtype=float)
    m = np.asarray(mag_frd_T, dtype=float)
    ratio = np.linalg.norm(m, axis=-1) / reference_field_T
    dip = field_dip_rad(m, quat_wxyz)
    dt = np.concatenate([[0.0], np.diff(t)])
    flags = _detect_batch(
        dt,
        np.ascontiguousarray(ratio),
        np.ascontiguousarray(dip),
        math.radians(reference_dip_deg),
        ratio_tol,
        math.radians(dip_tol_deg),
        smoothing_s,
        release_s,
    )
    return InterferenceDetection(flags, ratio, np.degrees(dip), flags_to_intervals(t, flags))


def flags_to_intervals(t_s, flags) -> list[tuple[float, float]]:
    """``[(start_s, end_s), ...]`` of the runs of True in ``flags`` (end = last flagged time)."""
    t = np.asarray(t_s, dtype=float)
    f = np.asarray(flags, dtype=bool).astype(np.int8)
    edges = np.diff(np.concatenate([[0], f, [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends, strict=True)]
