"""Classical INS baselines on a recording at rest (issue 11 ``static``; thesis §3.4, §6.2.1).

After an initial static alignment of ``alignment_s`` (levelling from the mean specific force,
turn-on gyro bias = mean rate minus the Earth rate, vertical accelerometer bias from |f| − g;
:func:`estimators.ins.strapdown_ned.align_static`), the NED strapdown runs free from the first
receiver fix:

* **C-INS**: attitude from the gyros (classical INS);
* **E-INS**: attitude from the drift-free attitude filter (``block.products["attitude"]``),
  the accelerometers integrated the same way.

Outputs: ``/world/ins`` and ``/map/ins`` (C-INS track), ``/ins/cins_sigma_m`` (the horizontal
1σ of the 15-state error-model covariance propagated over the same span,
:func:`~estimators.ins.strapdown_ned.static_error_covariance`) and ``/metrics/ins/cins_sigma_m``
at the end. With ``/truth/state`` (scoring only): ``/ins/cins_error_m``, ``/ins/eins_error_m``
(horizontal drift: INS displacement since the alignment minus the true one) and
``/metrics/ins/{cins,eins}_{rms,final}_m`` (RMS over the free-inertial span, value at the end).

Runs when the IMU is at rest for ``rest_share_min`` of the recording (a static test); a moving
recording is the vehicle stage's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from estimators.attitude.strapdown import detect_rest
from estimators.earth import geodetic_to_ned
from estimators.frames import device_heading_deg
from estimators.ins import strapdown_ned as sd
from navscope.pipeline import Block, require
from navscope.stages.attitude import first_fix, imu_frd
from navscope.stages.basic import log_track


@dataclass
class InsStaticSettings:
    enabled: bool = field(default=True, metadata={
        "doc": "run the C-INS / E-INS baselines on a static recording"})
    alignment_s: float = field(default=10.0, metadata={
        "doc": "initial static alignment (s): turn-on biases estimated and removed"})
    rest_share_min: float = field(default=0.95, metadata={
        "doc": "run only when the IMU is at rest for this share of the recording"})
    log_rate_hz: float = field(default=10.0, metadata={"doc": "rate of the logged series (Hz)"})


class InsStaticStage:
    """C-INS and E-INS free-inertial drift on a recording at rest (``/metrics/ins/...``)."""

    name = "ins"
    after = ("attitude",)  # stages whose products it reads
    Settings = InsStaticSettings

    def __init__(self, settings: InsStaticSettings):
        require(settings.alignment_s > 0, "ins.alignment_s must be positive")
        require(0.0 < settings.rest_share_min <= 1.0, "ins.rest_share_min must be in (0, 1]")
        require(settings.log_rate_hz > 0, "ins.log_rate_hz must be positive")
        self.settings = settings

    def wants(self, block: Block) -> bool:
        imu = block.columns.get("/imu")
        if imu is None or len(imu["stamp_ns"]) < 10 or first_fix(block) is None:
            return False
        t = np.asarray(imu["stamp_ns"], np.int64)
        if (t[-1] - t[0]) * 1e-9 < self.settings.alignment_s + 5.0:
            return False
        _, t_s, gyro, accel, _ = imu_frd(block)
        return float(np.mean(detect_rest(t_s, gyro, accel))) >= self.settings.rest_share_min

    def process(self, block: Block, sink) -> None:
        s = self.settings
        t_ns, t_s, gyro, accel, _ = imu_frd(block)
        lat_deg, lon_deg, h = first_fix(block)
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        k0 = int(np.searchsorted(t_s, t_s[0] + s.alignment_s))
        att = block.products.get("attitude")
        q_att = None
        if att is not None and np.array_equal(np.asarray(att["t_ns"], np.int64), t_ns):
            q_att = np.asarray(att["quat_wxyz_frd2ned"], float)
        # MEMS gyros cannot gyrocompass: the heading comes from the attitude filter (else 0)
        psi = 0.0
        if q_att is not None and np.isfinite(q_att[k0 - 1]).all():
            psi = math.radians(float(device_heading_deg(q_att[k0 - 1][None])[0]))
        al = sd.align_static(gyro[:k0], accel[:k0], lat, psi, h)
        st = sd.NavState(lat, lon, h, np.zeros(3), al.quat_wxyz_frd2ned)
        sl = slice(k0 - 1, None)
        tr = {"cins": sd.mechanize_ned(t_s[sl], gyro[sl], accel[sl], st, al.gyro_bias_frd_radps,
                                       al.accel_bias_frd_mps2)}
        if q_att is not None:
            q = q_att[sl].copy()
            q[~np.isfinite(q).all(axis=1)] = al.quat_wxyz_frd2ned
            tr["eins"] = sd.mechanize_ned(t_s[sl], gyro[sl], accel[sl], st, 0.0,
                                          al.accel_bias_frd_mps2, quat_wxyz_frd2ned=q)
        t_free = t_ns[sl]
        dec = max(1, int(round(1.0 / (s.log_rate_hz * float(np.median(np.diff(t_s)))))))
        c = tr["cins"]
        log_track(sink, block, "ins", t_free[::dec], np.degrees(c.lat_rad[::dec]),
                  np.degrees(c.lon_rad[::dec]), c.height_m[::dec])
        model = sd.ErrorModel()  # the datasheet figures of the 15-state model
        span_s = float(t_s[-1] - t_s[k0 - 1])
        tc, P = sd.static_error_covariance(sd.initial_covariance_after_alignment(
            model, s.alignment_s), lat, h, al.quat_wxyz_frd2ned, model, span_s, 0.1)
        sigma = np.sqrt(P[:, 0, 0] + P[:, 1, 1])
        sink.scalars("/ins/cins_sigma_m", t_free[0] + np.round(tc * 1e9).astype(np.int64), sigma)
        sink.metric("/metrics/ins/cins_sigma_m", float(sigma[-1]))
        sink.metric("/metrics/ins/free_inertial_s", span_s)
        block.products["events"].add(int(t_free[0]), f"ins: static alignment over {s.alignment_s:g}"
                                     f" s, then {span_s:.0f} s free inertial (C-INS"
                                     + (", E-INS)" if "eins" in tr else ")"), "INFO")
        if block.has("/truth/state"):
            self.score(block, sink, t_free, tr, dec)

    @staticmethod
    def score(block: Block, sink, t_ns, tracks, dec) -> None:
        """Horizontal drift against the truth (the only place that reads ``/truth/*``): the
        INS displacement since the alignment minus the true displacement."""
        truth = block.columns["/truth/state"]
        tt = np.asarray(truth["stamp_ns"], np.int64)
        lat_t = np.radians(np.interp(t_ns, tt, truth["lat_deg"]))
        lon_t = np.radians(np.interp(t_ns, tt, truth["lon_deg"]))
        h_t = np.interp(t_ns, tt, truth["height_m"])
        true_ne = geodetic_to_ned(lat_t, lon_t, h_t, lat_t[0], lon_t[0], h_t[0])[:, :2]
        for name, tr in tracks.items():
            ne = geodetic_to_ned(tr.lat_rad, tr.lon_rad, tr.height_m, tr.lat_rad[0],
                                 tr.lon_rad[0], tr.height_m[0])[:, :2]
            err = np.linalg.norm(ne - true_ne, axis=1)
            sink.scalars(f"/ins/{name}_error_m", t_ns[::dec], err[::dec])
            sink.metric(f"/metrics/ins/{name}_rms_m", float(np.sqrt(np.mean(err**2))))
            sink.metric(f"/metrics/ins/{name}_final_m", float(err[-1]))

    def finish(self, sink) -> None:
        pass

