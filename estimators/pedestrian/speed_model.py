"""Pedestrian speed models (thesis §3.5.2.2–3.5.2.3, eq. 3.39/3.40, eq. 6.26).

Linear model ``v = A·MEAN + B·FREQ + C·STD`` (STD = RMS1), features in m/s², Hz, m/s²:

- method 1 (``"global"``): one least-squares fit of (A, B, C) to the reference speed;
- method 2 (``"per_feature"``): one single-coefficient least-squares fit per feature,
  ``v ≈ k_i·p_i``, recombined with equal weights: ``v = (k_1·MEAN + k_2·FREQ + k_3·STD) / 3``,
  i.e. ``A = k_1/3, B = k_2/3, C = k_3/3`` (§3.5.2.3.1: "separate least square estimations are done
  for each parameter and the three results are then combined"; coefficients stable across paces).

Non-linear power model ``v = Σ α_i·p_i^β_i`` (eq. 3.39) by ``scipy.optimize.least_squares``,
globally or per feature with equal weights (the thesis's fallback when the global fit diverged).

Calibration takes a reference speed series as arrays (the application supplies GPS or RTK speed),
optionally only its first ``fraction`` (Fig. 3.33/3.34). :class:`SpeedClassTable` stores
per-speed-class coefficients chosen by the current FREQ (the no-GPS fallback, Table 3.8) and
round-trips through a plain dict (per user profile).

Calibration on a short stretch walked at one pace (the first minute, the first 20 %) excites one
direction of (A, B, C) only: MEAN, FREQ and STD then move together, and the unregularised fit
extrapolates to other paces with a wrong slope (4–30 % distance error on the seeded pocket walks).
:class:`SpeedModelPrior` is a Gaussian prior on (A, B, C) — the mean and spread of stored
whole-walk coefficients of several walkers (the thesis's stored coefficients, §3.5.2.3.1) — and
:func:`fit_linear_speed_model_prior` its Bayesian (ridge) update by the calibration epochs: the
directions the calibration excites follow the data, the others stay at the stored values.

:class:`PlacementSpeedModel` holds one model per device-placement class (leg / trunk,
:mod:`.placement`) chosen per sample, and :func:`fit_placement_prior` updates each class's prior
by that class's calibration epochs: MEAN and STD depend on the placement, FREQ does not.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

METHOD_GLOBAL = "global"
METHOD_PER_FEATURE = "per_feature"


def _stack(mean_mps2, freq_hz, std_mps2) -> np.ndarray:
    return np.column_stack([np.asarray(mean_mps2, float), np.asarray(freq_hz, float),
                            np.asarray(std_mps2, float)])


@dataclass
class LinearSpeedModel:
    """``v = A·MEAN + B·FREQ + C·STD`` (eq. 3.40): A, C in (m/s)/(m/s²), B in m (per step)."""

    coef_mean_s: float
    coef_freq_m: float
    coef_std_s: float
    method: str = METHOD_GLOBAL

    @property
    def coefficients(self) -> np.ndarray:
        return np.array([self.coef_mean_s, self.coef_freq_m, self.coef_std_s])

    def speed_mps(self, mean_mps2, freq_hz, std_mps2) -> np.ndarray:
        """Modelled speed (m/s), ≥ 0."""
        v = _stack(mean_mps2, freq_hz, std_mps2) @ self.coefficients
        return np.maximum(v, 0.0)

    def to_dict(self) -> dict:
        return {"type": "linear", "coef_mean_s": float(self.coef_mean_s),
                "coef_freq_m": float(self.coef_freq_m), "coef_std_s": float(self.coef_std_s),
                "method": self.method}

    @classmethod
    def from_dict(cls, d: dict) -> LinearSpeedModel:
        return cls(float(d["coef_mean_s"]), float(d["coef_freq_m"]), float(d["coef_std_s"]),
                   str(d.get("method", METHOD_GLOBAL)))


RCOND = 1e-2
"""Singular values below this fraction of the largest are ignored by the method-1 fit."""


def fit_linear_speed_model(mean_mps2, freq_hz, std_mps2, ref_speed_mps,
                           method: str = METHOD_GLOBAL) -> LinearSpeedModel:
    """Least-squares fit of eq. 3.40 by method 1 (``"global"``) or 2 (``"per_feature"``)."""
    x = _stack(mean_mps2, freq_hz, std_mps2)
    v = np.asarray(ref_speed_mps, float)
    ok = np.all(np.isfinite(x), axis=1) & np.isfinite(v)
    x, v = x[ok], v[ok]
    if v.size < 3:
        raise ValueError("need at least 3 finite samples to fit the speed model")
    if method == METHOD_GLOBAL:
        # truncated SVD on unit-RMS columns: directions the calibration data do not excite
        # (one pace only: FREQ and STD nearly constant, MEAN ≈ g always) are left at zero
        # instead of taking arbitrary huge opposite weights (a scale fit in the limit)
        scale = np.sqrt(np.mean(x * x, axis=0))
        scale[scale == 0] = 1.0
        coef, *_ = np.linalg.lstsq(x / scale, v, rcond=RCOND)
        coef = coef / scale
    elif method == METHOD_PER_FEATURE:
        k = (x * v[:, None]).sum(axis=0) / np.maximum((x * x).sum(axis=0), 1e-300)
        coef = k / 3.0
    else:
        raise ValueError(f"unknown method {method!r}")
    return LinearSpeedModel(float(coef[0]), float(coef[1]), float(coef[2]), method)


@dataclass
class SpeedModelPrior:
    """Gaussian prior ``(A, B, C) ~ N(mean, cov)`` on the eq. 3.40 coefficients and the
    per-epoch speed noise ``noise_mps`` (m/s) the calibration epochs are weighted with.

    ``mean``/``cov``: mean and covariance of whole-walk calibrations of several walkers
    (:meth:`from_models`); ``noise_mps``: RMS residual of those calibrations inflated by the square
    root of the number of epochs one feature window spans (consecutive 1 Hz epochs of 2 s windows
    are not independent). ``source`` says where the numbers come from."""

    mean: np.ndarray
    cov: np.ndarray
    noise_mps: float
    source: str = ""

    @property
    def model(self) -> LinearSpeedModel:
        """The prior mean as a model (the no-GPS fallback)."""
        return LinearSpeedModel(*map(float, self.mean), method="prior")

    @classmethod
    def from_models(cls, coefficients, residual_rms_mps: float, epochs_per_window: float = 2.0,
                    rel_floor: float = 0.02, source: str = "") -> SpeedModelPrior:
        """Prior from whole-walk coefficient vectors ``(K, 3)``: their mean and covariance, the
        covariance floored by ``(rel_floor·|mean_i|)²`` on the diagonal (a K-walk covariance is
        rank ≤ K−1; the floor keeps every direction open to the data)."""
        c = np.atleast_2d(np.asarray(coefficients, float))
        if c.shape[0] < 2 or c.shape[1] != 3:
            raise ValueError("need at least two (A, B, C) coefficient vectors")
        mean = c.mean(axis=0)
        cov = np.cov(c.T) + np.diag((rel_floor * np.abs(mean)) ** 2 + 1e-12)
        noise = float(residual_rms_mps) * np.sqrt(max(float(epochs_per_window), 1.0))
        return cls(mean, cov, noise, source)

    def to_dict(self) -> dict:
        return {"type": "gaussian_prior", "mean": [float(x) for x in self.mean],
                "cov": [[float(x) for x in row] for row in self.cov],
                "noise_mps": float(self.noise_mps), "source": self.source}

    @classmethod
    def from_dict(cls, d: dict) -> SpeedModelPrior:
        mean = np.array(d["mean"], float)
        cov = np.array(d["cov"], float)
        if mean.shape != (3,) or cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
            raise ValueError("prior needs a 3-vector mean and a 3×3 covariance")
        if np.any(np.linalg.eigvalsh(0.5 * (cov + cov.T)) <= 0):
            raise ValueError("prior covariance is not positive definite")
        noise = float(d["noise_mps"])
        if not noise > 0:
            raise ValueError("prior noise_mps must be positive")
        return cls(mean, cov, noise, str(d.get("source", "")))


def fit_linear_speed_model_prior(mean_mps2, freq_hz, std_mps2, ref_speed_mps,
                                 prior: SpeedModelPrior, weight: float = 1.0
                                 ) -> LinearSpeedModel:
    """Posterior mean of eq. 3.40 under ``prior`` (Bayesian linear regression = ridge toward
    the stored coefficients): ``c = c0 + (XᵀX + σ²·P⁻¹/w)⁻¹·Xᵀ(v − X·c0)`` with X the (MEAN,
    FREQ, STD) rows, σ = ``prior.noise_mps``, P = ``prior.cov`` and w = ``weight`` (w → ∞: the
    unregularised fit; w → 0: the prior mean). No samples ⇒ the prior mean."""
    x = _stack(mean_mps2, freq_hz, std_mps2)
    v = np.asarray(ref_speed_mps, float)
    ok = np.all(np.isfinite(x), axis=1) & np.isfinite(v)
    x, v = x[ok], v[ok]
    c0 = np.asarray(prior.mean, float)
    if not weight > 0:
        raise ValueError("prior weight must be positive")
    info = np.linalg.inv(prior.cov) * (prior.noise_mps**2 / weight)
    coef = c0 + np.linalg.solve(x.T @ x + info, x.T @ (v - x @ c0))
    return LinearSpeedModel(float(coef[0]), float(coef[1]), float(coef[2]), "prior_update")


@dataclass
class PowerSpeedModel:
    """``v = α1·MEAN^β1 + α2·FREQ^β2 + α3·STD^β3`` (eq. 3.39)."""

    alpha: np.ndarray
    beta: np.ndarray
    method: str = METHOD_GLOBAL

    def speed_mps(self, mean_mps2, freq_hz, std_mps2) -> np.ndarray:
        x = np.maximum(_stack(mean_mps2, freq_hz, std_mps2), 1e-9)
        return np.maximum((np.asarray(self.alpha) * x ** np.asarray(self.beta)).sum(axis=1), 0.0)

    def to_dict(self) -> dict:
        return {"type": "power", "alpha": [float(a) for a in self.alpha],
                "beta": [float(b) for b in self.beta], "method": self.method}

    @classmethod
    def from_dict(cls, d: dict) -> PowerSpeedModel:
        return cls(np.array(d["alpha"], float), np.array(d["beta"], float),
                   str(d.get("method", METHOD_GLOBAL)))


def fit_power_speed_model(mean_mps2, freq_hz, std_mps2, ref_speed_mps,
                          method: str = METHOD_GLOBAL) -> PowerSpeedModel:
    """Non-linear least squares (trust-region, ``scipy.optimize.least_squares``) of eq. 3.39,
    globally or per feature (each ``v ≈ α_i p_i^β_i`` alone, then recombined with weights 1/3).
    Exponents are bounded to [−4, 4]."""
    x = np.maximum(_stack(mean_mps2, freq_hz, std_mps2), 1e-9)
    v = np.asarray(ref_speed_mps, float)
    ok = np.all(np.isfinite(x), axis=1) & np.isfinite(v)
    x, v = x[ok], v[ok]
    if method == METHOD_PER_FEATURE:
        alpha, beta = np.zeros(3), np.zeros(3)
        for i in range(3):
            k0 = float(np.dot(x[:, i], v) / np.dot(x[:, i], x[:, i]))
            res = optimize.least_squares(lambda p, xi=x[:, i]: p[0] * xi ** p[1] - v, [k0, 1.0],
                                         bounds=([-np.inf, -4.0], [np.inf, 4.0]))
            alpha[i], beta[i] = res.x[0] / 3.0, res.x[1]
        return PowerSpeedModel(alpha, beta, METHOD_PER_FEATURE)
    lin = fit_linear_speed_model(x[:, 0], x[:, 1], x[:, 2], v)
    p0 = np.concatenate([lin.coefficients, np.ones(3)])

    def resid(p):
        return (p[:3] * x ** p[3:]).sum(axis=1) - v

    res = optimize.least_squares(resid, p0, bounds=([-np.inf] * 3 + [-4.0] * 3,
                                                    [np.inf] * 3 + [4.0] * 3))
    return PowerSpeedModel(res.x[:3], res.x[3:], METHOD_GLOBAL)


# --------------------------------------------------------------------------- calibration
def reference_samples(time_s, mean_mps2, freq_hz, std_mps2, ref_time_s, ref_speed_mps,
                      fraction: float = 1.0, walking=None, min_speed_mps: float = 0.3,
                      return_times: bool = False):
    """Features interpolated at the reference epochs and the matching reference speeds.

    Keeps epochs inside the first ``fraction`` of the reference time span, inside the feature
    record, with reference speed ≥ ``min_speed_mps`` and (if given) walking at that epoch
    (nearest feature sample). Returns ``(features (M, 3), speed (M,))``, plus the kept epoch
    times (s) with ``return_times``."""
    t = np.asarray(time_s, float)
    tr = np.asarray(ref_time_s, float)
    vr = np.asarray(ref_speed_mps, float)
    t_end = tr[0] + fraction * (tr[-1] - tr[0])
    sel = (tr <= t_end + 1e-9) & (tr >= t[0]) & (tr <= t[-1]) & np.isfinite(vr)
    sel &= vr >= min_speed_mps
    if walking is not None:
        k = np.clip(np.searchsorted(t, tr), 0, t.size - 1)
        sel &= np.asarray(walking, bool)[k]
    tr, vr = tr[sel], vr[sel]
    feats = np.column_stack([np.interp(tr, t, np.asarray(c, float))
                             for c in (mean_mps2, freq_hz, std_mps2)])
    return (feats, vr, tr) if return_times else (feats, vr)


def calibrate_speed_model(time_s, mean_mps2, freq_hz, std_mps2, ref_time_s, ref_speed_mps,
                          method: str = METHOD_GLOBAL, fraction: float = 1.0, walking=None,
                          min_speed_mps: float = 0.3, prior: SpeedModelPrior | None = None
                          ) -> LinearSpeedModel:
    """Fit eq. 3.40 against a reference speed series (GPS/RTK speed over ground, m/s), using its
    first ``fraction`` only if asked (§3.5.2.3.4). Features should be centred windows (or the
    reference delayed by half the causal window) so that both describe the same interval.
    With ``prior`` (method 1 only) the fit is the Bayesian update of the stored coefficients."""
    feats, vr = reference_samples(time_s, mean_mps2, freq_hz, std_mps2, ref_time_s,
                                  ref_speed_mps, fraction, walking, min_speed_mps)
    if prior is not None and method == METHOD_GLOBAL:
        return fit_linear_speed_model_prior(feats[:, 0], feats[:, 1], feats[:, 2], vr, prior)
    return fit_linear_speed_model(feats[:, 0], feats[:, 1], feats[:, 2], vr, method)


@dataclass
class PlacementSpeedModel:
    """One eq. 3.40 model per device-placement class (:mod:`.placement`: ``LEG`` pocket,
    ``TRUNK`` hand / ear / belt), chosen per sample by the recognised placement: the MEAN and STD
    of ``|f|`` depend on where the device is carried, so coefficients of one placement are biased
    in another."""

    models: dict  # placement code -> LinearSpeedModel | SpeedClassTable

    def speed_mps(self, mean_mps2, freq_hz, std_mps2, placement) -> np.ndarray:
        """Speed (m/s, ≥ 0) with the model of each sample's placement class (int array; samples
        of a class without a model get 0)."""
        pl = np.asarray(placement)
        x = _stack(mean_mps2, freq_hz, std_mps2)
        v = np.zeros(x.shape[0])
        for code, model in self.models.items():
            sel = pl == code
            if sel.any():
                v[sel] = model.speed_mps(x[sel, 0], x[sel, 1], x[sel, 2])
        return v


def fit_placement_prior(x, v, placement_at_epochs, priors: dict, weight: float = 1.0
                        ) -> tuple[PlacementSpeedModel, dict[int, int]]:
    """Per placement class c, the Bayesian update (:func:`fit_linear_speed_model_prior`) of
    ``priors[c]`` by the calibration epochs recognised in class c (none ⇒ the prior mean of c).
    ``x`` (M, 3) features and ``v`` (M,) reference speed at the epochs. Returns the model and the
    number of epochs per class."""
    pl = np.asarray(placement_at_epochs)
    x = np.asarray(x, float).reshape(-1, 3)
    v = np.asarray(v, float)
    models, counts = {}, {}
    for code, prior in priors.items():
        sel = pl == code
        counts[code] = int(np.count_nonzero(sel))
        models[code] = fit_linear_speed_model_prior(x[sel, 0], x[sel, 1], x[sel, 2], v[sel],
                                                    prior, weight)
    return PlacementSpeedModel(models), counts


def distance_m(time_s, speed_mps) -> float:
    """Travelled distance (m): trapezoidal integral of the speed."""
    return float(np.trapezoid(np.asarray(speed_mps, float), np.asarray(time_s, float)))


def distance_error_percent(time_s, speed_mps, ref_distance_m: float) -> float:
    """Signed distance error in percent of the reference distance (Fig. 3.29, Table 3.8)."""
    return 100.0 * (distance_m(time_s, speed_mps) - ref_distance_m) / ref_distance_m


# --------------------------------------------------------------------------- class tables
@dataclass
class SpeedClassTable:
    """Per-speed-class linear coefficients selected by FREQ (§3.5.2.3.1, Table 3.8).

    ``edges_hz`` are the class boundaries on FREQ (K−1 inner edges ⇒ K classes); ``models[i]``
    the coefficients of class i (``None`` = not calibrated: the nearest calibrated class is used).
    """

    edges_hz: list[float]
    models: list[LinearSpeedModel | None] = field(default_factory=list)
    profile: str = "default"

    def __post_init__(self):
        if not self.models:
            self.models = [None] * (len(self.edges_hz) + 1)
        if len(self.models) != len(self.edges_hz) + 1:
            raise ValueError("need len(edges_hz) + 1 class models")

    def class_index(self, freq_hz) -> np.ndarray:
        """Class of each FREQ value (Hz)."""
        return np.searchsorted(np.asarray(self.edges_hz, float), np.asarray(freq_hz, float),
                               side="right")

    def _resolved(self) -> np.ndarray:
        """(K, 3) coefficients, empty classes filled from the nearest calibrated class."""
        have = [i for i, m in enumerate(self.models) if m is not None]
        if not have:
            raise ValueError("speed class table has no calibrated class")
        out = np.empty((len(self.models), 3))
        for i in range(len(self.models)):
            j = min(have, key=lambda h: (abs(h - i), h))
            out[i] = self.models[j].coefficients
        return out

    def model_for(self, freq_hz: float) -> LinearSpeedModel:
        c = self._resolved()[int(self.class_index(freq_hz))]
        return LinearSpeedModel(*map(float, c), method="class_table")

    def speed_mps(self, mean_mps2, freq_hz, std_mps2) -> np.ndarray:
        """Speed (m/s) with the coefficients of the class of each sample's FREQ."""
        f = np.asarray(freq_hz, float)
        cls = self.class_index(np.where(np.isfinite(f), f, 0.0))
        coef = self._resolved()[cls]
        return np.maximum(np.einsum("ij,ij->i", _stack(mean_mps2, f, std_mps2), coef), 0.0)

    @classmethod
    def from_calibrations(cls, edges_hz, calibrations, profile: str = "default"
                          ) -> SpeedClassTable:
        """Table whose class coefficients are the means of the calibrated models
        ``calibrations = [(walk mean FREQ Hz, LinearSpeedModel), ...]`` falling in each class
        (the thesis's "mean regression coefficients" of a speed range)."""
        table = cls(list(map(float, edges_hz)), profile=profile)
        groups: dict[int, list[np.ndarray]] = {}
        for f, m in calibrations:
            groups.setdefault(int(table.class_index(f)), []).append(m.coefficients)
        for i, cs in groups.items():
            c = np.mean(cs, axis=0)
            table.models[i] = LinearSpeedModel(*map(float, c), method="class_mean")
        return table

    @classmethod
    def fit(cls, edges_hz, mean_mps2, freq_hz, std_mps2, ref_speed_mps,
            method: str = METHOD_PER_FEATURE, min_samples: int = 10,
            profile: str = "default") -> SpeedClassTable:
        """Fit one model per FREQ class on the samples of that class."""
        table = cls(list(map(float, edges_hz)), profile=profile)
        x = _stack(mean_mps2, freq_hz, std_mps2)
        v = np.asarray(ref_speed_mps, float)
        c = table.class_index(x[:, 1])
        for i in range(len(table.models)):
            sel = c == i
            if np.count_nonzero(sel) >= min_samples:
                table.models[i] = fit_linear_speed_model(x[sel, 0], x[sel, 1], x[sel, 2],
                                                         v[sel], method)
        return table

    def to_dict(self) -> dict:
        return {"profile": self.profile, "edges_hz": [float(e) for e in self.edges_hz],
                "models": [None if m is None else m.to_dict() for m in self.models]}

    @classmethod
    def from_dict(cls, d: dict) -> SpeedClassTable:
        models = [None if m is None else LinearSpeedModel.from_dict(m) for m in d["models"]]
        return cls(list(map(float, d["edges_hz"])), models, str(d.get("profile", "default")))


STAIR_GOING_M = 0.28
"""Typical stair going (tread depth, m): building codes put it at 0.25–0.32 m (with a 0.15–0.19 m
rise); 0.28 m is the common design value."""


def stair_speed_mps(freq_hz, going_m: float = STAIR_GOING_M) -> np.ndarray:
    """Horizontal speed on stairs (m/s): one tread per step, ``v = FREQ·going``.

    The level-walking models above read the stair gait (a high step frequency, strong vertical
    accelerations) as a brisk walk: 1.1–1.4 m/s where the walker climbs at 0.5 m/s. On stairs the
    horizontal progress per step is fixed by the tread, not by the gait. ``freq_hz``: step
    frequency (Hz, the FREQ feature); NaN stays NaN."""
    return np.asarray(freq_hz, float) * float(going_m)


def in_intervals(time_s, intervals_s) -> np.ndarray:
    """Mask of the samples ``time_s`` (s) inside any ``(start_s, end_s)`` interval (closed)."""
    t = np.asarray(time_s, float)
    mask = np.zeros(t.shape, bool)
    for a, b in intervals_s:
        mask |= (t >= a) & (t <= b)
    return mask
