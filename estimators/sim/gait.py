"""Gait model of a walker and the smooth motion profiles every truth trajectory is built from.

- :class:`SmoothProfile` — a scalar function of time made of non-overlapping quintic smoothstep
  transitions (C², ``S(u) = 10u³ − 15u⁴ + 6u⁵``) plus sinusoids, with exact first/second
  derivatives and exact antiderivative. Truth kinematics are evaluated from these functions at any
  time, so angular rates and accelerations are consistent with attitude and velocity to round-off
  (the truth is a yardstick: integrating it must give it back).
- :class:`WalkerProfile` — one person's gait (THESIS_NOTES §2.5: the speed model depends on the
  person): step frequency as a linear function of speed (1.4–2.3 Hz over 0.6–2.0 m/s), hip
  acceleration amplitudes (vertical ±2–4 m/s², forward ±1–2 m/s², lateral ±0.5–1 m/s²) and the
  thigh swing amplitude (±20–30°). :func:`walker_profile` returns the two built-in walkers ``"A"``
  and ``"B"`` (different step-length/frequency relations).
- :class:`GaitKinematics` — continuous-time gait of one walk: speed, walking direction, step
  phase/frequency, hip oscillation in the walking frame and thigh swing angle, all functions of t.

Walking frame W: x along the walking direction (horizontal), y to the right, z down. Step phase
φ advances by 2π per step (heel strike of either foot at φ = 2πk); the stride (two steps, one
gait cycle of one leg) has phase φ/2. Vertical and forward hip motion is at the step frequency and
its 2nd harmonic, lateral sway at the stride frequency (= half the step frequency) and its 3rd
harmonic — the body sways once left and once right per stride.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _smoothstep(u, order: int):
    """Quintic smoothstep S(u) on [0, 1] and its derivatives (order 0, 1, 2) or its integral
    from 0 (order −1); ``u`` must already be clipped to [0, 1]."""
    if order == 0:
        return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
    if order == 1:
        return 30.0 * u * u * (1.0 - u) ** 2
    if order == 2:
        return 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    if order == -1:
        return u**4 * (2.5 + u * (-3.0 + u))
    raise ValueError(order)


@dataclass
class SmoothProfile:
    """Scalar profile ``x(t) = initial + Σ Δ_i·S((t − t_i)/T_i) + Σ A_j·sin(2π f_j t + c_j)``.

    Transitions (``starts_s``, ``durations_s``, ``deltas``) must be sorted and non-overlapping.
    Units are those of ``initial``/``deltas`` (documented by the owner of the profile).
    """

    initial: float = 0.0
    starts_s: list[float] = field(default_factory=list)
    durations_s: list[float] = field(default_factory=list)
    deltas: list[float] = field(default_factory=list)
    sine_amplitudes: list[float] = field(default_factory=list)
    sine_freqs_hz: list[float] = field(default_factory=list)
    sine_phases_rad: list[float] = field(default_factory=list)

    def add(self, start_s: float, duration_s: float, delta: float) -> float:
        """Append a transition of ``delta`` over ``duration_s`` starting at ``start_s`` (after the
        end of the previous one); returns its end time."""
        if self.starts_s:
            end_prev = self.starts_s[-1] + self.durations_s[-1]
            if start_s < end_prev - 1e-9:
                raise ValueError("profile transitions overlap")
        if duration_s <= 0.0:
            raise ValueError("transition duration must be positive")
        self.starts_s.append(float(start_s))
        self.durations_s.append(float(duration_s))
        self.deltas.append(float(delta))
        return start_s + duration_s

    def add_sine(self, amplitude: float, freq_hz: float, phase_rad: float) -> None:
        """Add a sinusoid ``amplitude·sin(2π·freq·t + phase)``."""
        self.sine_amplitudes.append(float(amplitude))
        self.sine_freqs_hz.append(float(freq_hz))
        self.sine_phases_rad.append(float(phase_rad))

    def final_value(self) -> float:
        """Value after the last transition (sinusoids excluded)."""
        return self.initial + float(np.sum(self.deltas))

    def _index(self, t):
        starts = np.asarray(self.starts_s)
        idx = np.searchsorted(starts, t, side="right") - 1
        return idx

    def __call__(self, t, order: int = 0) -> np.ndarray:
        """Value (order 0), first (1) or second (2) time derivative at times ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        out = np.full(t.shape, self.initial if order == 0 else 0.0)
        if self.starts_s:
            starts = np.asarray(self.starts_s)
            durs = np.asarray(self.durations_s)
            deltas = np.asarray(self.deltas)
            idx = self._index(t)
            has = idx >= 0
            i = np.where(has, idx, 0)
            u = np.clip((t - starts[i]) / durs[i], 0.0, 1.0)
            if order == 0:
                before = np.concatenate([[0.0], np.cumsum(deltas)[:-1]])
                out += np.where(has, before[i] + deltas[i] * _smoothstep(u, 0), 0.0)
            else:
                out += np.where(has, deltas[i] * _smoothstep(u, order) / durs[i] ** order, 0.0)
        for amp, freq, phase in zip(
            self.sine_amplitudes, self.sine_freqs_hz, self.sine_phases_rad, strict=True
        ):
            w = 2.0 * np.pi * freq
            arg = w * t + phase
            if order == 0:
                out += amp * np.sin(arg)
            elif order == 1:
                out += amp * w * np.cos(arg)
            else:
                out += -amp * w * w * np.sin(arg)
        return out

    def integral(self, t) -> np.ndarray:
        """Exact antiderivative ``∫_0^t x(τ) dτ`` (transitions must start at t ≥ 0)."""
        t = np.asarray(t, dtype=float)
        out = self.initial * t
        if self.starts_s:
            starts = np.asarray(self.starts_s)
            durs = np.asarray(self.durations_s)
            deltas = np.asarray(self.deltas)
            idx = self._index(t)
            has = idx >= 0
            i = np.where(has, idx, 0)
            cum_delta = np.concatenate([[0.0], np.cumsum(deltas)[:-1]])
            cum_moment = np.concatenate([[0.0], np.cumsum(deltas * (starts + 0.5 * durs))[:-1]])
            u = np.clip((t - starts[i]) / durs[i], 0.0, 1.0)
            current = deltas[i] * (
                durs[i] * _smoothstep(u, -1) + np.maximum(t - starts[i] - durs[i], 0.0)
            )
            out = out + np.where(has, cum_delta[i] * t - cum_moment[i] + current, 0.0)
        for amp, freq, phase in zip(
            self.sine_amplitudes, self.sine_freqs_hz, self.sine_phases_rad, strict=True
        ):
            w = 2.0 * np.pi * freq
            out = out - amp / w * (np.cos(w * t + phase) - np.cos(phase))
        return out


@dataclass(frozen=True)
class WalkerProfile:
    """Gait parameters of one walker (defaults: walker "A"). Speeds m/s, frequencies Hz,
    accelerations m/s² (amplitude of the fundamental), angles degrees."""

    name: str = "A"
    """Label of the walker."""
    step_freq_ref_hz: float = 1.87
    """Step frequency at ``speed_ref_mps`` (Hz)."""
    step_freq_per_speed_hz_per_mps: float = 0.57
    """Slope of step frequency vs speed (Hz per m/s): f = f_ref + k·(v − v_ref)."""
    speed_ref_mps: float = 1.3
    """Reference walking speed (m/s)."""
    vertical_accel_ref_mps2: float = 2.9
    """Vertical hip acceleration amplitude at the reference speed (m/s²)."""
    vertical_accel_per_speed: float = 1.4
    """Increase of the vertical amplitude per m/s of speed (m/s² per m/s)."""
    forward_accel_ref_mps2: float = 1.4
    """Forward hip acceleration amplitude at the reference speed (m/s²)."""
    forward_accel_per_speed: float = 0.7
    """Increase of the forward amplitude per m/s (m/s² per m/s)."""
    lateral_accel_ref_mps2: float = 0.7
    """Lateral hip acceleration amplitude at the reference speed (m/s², at the stride frequency)."""
    lateral_accel_per_speed: float = 0.25
    """Increase of the lateral amplitude per m/s (m/s² per m/s)."""
    vertical_harmonic2_ratio: float = 0.35
    """Acceleration ratio of the 2nd to the 1st harmonic, vertical."""
    forward_harmonic2_ratio: float = 0.45
    """Acceleration ratio of the 2nd to the 1st harmonic, forward."""
    lateral_harmonic3_ratio: float = 0.3
    """Acceleration ratio of the 3rd stride harmonic to the stride fundamental, lateral."""
    thigh_swing_ref_deg: float = 25.0
    """Thigh pitch amplitude at the reference speed (deg)."""
    thigh_swing_per_speed_deg: float = 6.0
    """Increase of the thigh swing amplitude per m/s (deg per m/s)."""
    amplitude_variability: float = 0.08
    """Relative slow variation of the oscillation amplitudes (fraction; step-to-step variation)."""
    frequency_variability: float = 0.01
    """Relative slow variation of the step frequency (fraction)."""
    heading_wander_deg: float = 2.0
    """Amplitude of the slow weaving of the walking direction while walking (deg)."""

    def step_frequency_hz(self, speed_mps):
        """Step frequency (Hz) for a walking speed (m/s) — the walker's speed/frequency law."""
        return self.step_freq_ref_hz + self.step_freq_per_speed_hz_per_mps * (
            np.asarray(speed_mps) - self.speed_ref_mps
        )

    def step_length_m(self, speed_mps):
        """Step length (m) = speed / step frequency."""
        return np.asarray(speed_mps) / self.step_frequency_hz(speed_mps)


_WALKERS = {
    "A": WalkerProfile(),
    "B": WalkerProfile(
        name="B",
        step_freq_ref_hz=1.75,
        step_freq_per_speed_hz_per_mps=0.43,
        vertical_accel_ref_mps2=2.5,
        vertical_accel_per_speed=1.2,
        forward_accel_ref_mps2=1.2,
        forward_accel_per_speed=0.6,
        lateral_accel_ref_mps2=0.55,
        lateral_accel_per_speed=0.2,
        vertical_harmonic2_ratio=0.5,
        forward_harmonic2_ratio=0.3,
        thigh_swing_ref_deg=22.0,
        thigh_swing_per_speed_deg=5.0,
    ),
}


def walker_profile(name: str) -> WalkerProfile:
    """Built-in walker: ``"A"`` (f = 1.87 + 0.57·(v − 1.3) Hz, steps 0.41–0.88 m) or ``"B"``
    (f = 1.75 + 0.43·(v − 1.3) Hz: longer, slower steps, 0.41–0.99 m)."""
    try:
        return _WALKERS[name]
    except KeyError:
        raise ValueError(f"unknown walker {name!r}; known: {sorted(_WALKERS)}") from None


def _onset(speed_mps):
    """Smooth 0→1 gait activity factor: 0 at rest, 1 from 0.5 m/s (oscillations fade in/out)."""
    return _smoothstep(np.clip(np.asarray(speed_mps) / 0.5, 0.0, 1.0), 0)


@dataclass
class GaitKinematics:
    """Continuous-time gait of one walk; every method takes times ``t`` (s, any shape).

    ``speed`` (m/s, horizontal along-path speed), ``heading_base`` (rad, planned walking direction),
    ``vertical_speed`` (m/s, up, stairs), ``freq_boost`` (Hz, extra step frequency on stairs);
    ``wander``, ``amp_mod`` (3 axes), ``freq_mod`` are zero-mean sinusoid sums (slow variability).
    """

    walker: WalkerProfile
    speed: SmoothProfile
    heading_base: SmoothProfile
    vertical_speed: SmoothProfile
    freq_boost: SmoothProfile
    wander: SmoothProfile
    freq_mod: SmoothProfile
    amp_mod: tuple[SmoothProfile, SmoothProfile, SmoothProfile]
    height0_m: float = 0.0

    def walking_heading(self, t, order: int = 0):
        """Walking direction ψ (rad, azimuth from north) and its derivatives: planned direction +
        weaving scaled by speed/v_ref (no weaving at rest)."""
        k = 1.0 / self.walker.speed_ref_mps
        base = self.heading_base(t, order)
        w = [self.wander(t, o) for o in range(order + 1)]
        v = [self.speed(t, o) for o in range(order + 1)]
        if order == 0:
            return base + k * w[0] * v[0]
        if order == 1:
            return base + k * (w[1] * v[0] + w[0] * v[1])
        return base + k * (w[2] * v[0] + 2.0 * w[1] * v[1] + w[0] * v[2])

    def step_frequency_hz(self, t):
        """Instantaneous step frequency (Hz)."""
        wk = self.walker
        base = wk.step_freq_ref_hz + wk.step_freq_per_speed_hz_per_mps * (
            self.speed(t) - wk.speed_ref_mps
        )
        return base + self.freq_boost(t) + wk.step_freq_ref_hz * self.freq_mod(t)

    def step_phase_rad(self, t):
        """Step phase φ = 2π∫f dt (rad), exact (all terms are profile integrals)."""
        wk = self.walker
        t = np.asarray(t, dtype=float)
        cycles = (
            (wk.step_freq_ref_hz - wk.step_freq_per_speed_hz_per_mps * wk.speed_ref_mps) * t
            + wk.step_freq_per_speed_hz_per_mps * self.speed.integral(t)
            + self.freq_boost.integral(t)
            + wk.step_freq_ref_hz * self.freq_mod.integral(t)
        )
        return 2.0 * np.pi * cycles

    def height_m(self, t, order: int = 0):
        """Height above the start (m, up) and its derivatives."""
        if order == 0:
            return self.height0_m + self.vertical_speed.integral(t)
        return self.vertical_speed(t, order - 1)

    def _amplitudes(self, speed):
        wk = self.walker
        dv = speed - wk.speed_ref_mps
        on = _onset(speed)
        vert = on * np.maximum(wk.vertical_accel_ref_mps2 + wk.vertical_accel_per_speed * dv, 0.0)
        fwd = on * np.maximum(wk.forward_accel_ref_mps2 + wk.forward_accel_per_speed * dv, 0.0)
        lat = on * np.maximum(wk.lateral_accel_ref_mps2 + wk.lateral_accel_per_speed * dv, 0.0)
        swing = on * np.deg2rad(wk.thigh_swing_ref_deg + wk.thigh_swing_per_speed_deg * dv)
        return vert, fwd, lat, swing

    def hip_offset_w_m(self, t) -> np.ndarray:
        """Hip oscillation (..., 3) in the walking frame (m) relative to the smooth path point.

        Displacement amplitudes are acceleration amplitudes / (2π·h·f)² so that the hip
        accelerations have the walker's magnitudes. Vertical: lowest hip (largest upward
        acceleration) at heel strike; forward: deceleration just after heel strike."""
        wk = self.walker
        t = np.asarray(t, dtype=float)
        speed = self.speed(t)
        vert, fwd, lat, _ = self._amplitudes(speed)
        f_nom = np.maximum(wk.step_frequency_hz(speed), 0.3)
        w = 2.0 * np.pi * f_nom
        phase = self.step_phase_rad(t)
        mx, my, mz = (1.0 + m(t) for m in self.amp_mod)
        out = np.empty(t.shape + (3,))
        out[..., 0] = (
            mx
            * fwd
            / w**2
            * (np.sin(phase) + wk.forward_harmonic2_ratio / 4.0 * np.sin(2.0 * phase + 0.6))
        )
        ws = 0.5 * w
        out[..., 1] = (
            my
            * lat
            / ws**2
            * (np.cos(0.5 * phase) + wk.lateral_harmonic3_ratio / 9.0 * np.cos(1.5 * phase + 0.4))
        )
        out[..., 2] = (
            mz
            * vert
            / w**2
            * (np.cos(phase) + wk.vertical_harmonic2_ratio / 4.0 * np.cos(2.0 * phase + 0.9))
        )
        return out

    def thigh_swing_rad(self, t):
        """Pitch of the (right) thigh about the walker's right axis (rad): positive = knee forward
        (hip flexion), maximal just before that leg's heel strike, at the stride frequency."""
        t = np.asarray(t, dtype=float)
        _, _, _, swing = self._amplitudes(self.speed(t))
        return swing * (1.0 + self.amp_mod[0](t)) * np.cos(0.5 * self.step_phase_rad(t) + 0.3)

    def pelvis_yaw_rad(self, t, amplitude_rad: float):
        """Pelvis yaw oscillation about the vertical (rad) at the stride frequency."""
        t = np.asarray(t, dtype=float)
        on = _onset(self.speed(t))
        return amplitude_rad * on * np.sin(0.5 * self.step_phase_rad(t))
