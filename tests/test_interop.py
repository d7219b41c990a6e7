"""A navscope recording opens in Rerun's own MCAP importer: IMU as scalars, the fix as GeoPoints."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest
import rerun as rr

from tests.recordings import write_circle_recording


def _rerun_cli():
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.exists() else shutil.which("rerun")


def test_rerun_mcap_importer_understands_imu_and_fix(tmp_path):
    cli = _rerun_cli()
    if cli is None:
        pytest.skip("the rerun CLI of rerun-sdk is not on PATH")
    mcap_path, rrd_path = tmp_path / "walk.mcap", tmp_path / "walk.rrd"
    written = write_circle_recording(mcap_path, duration_s=5.0)
    subprocess.run([cli, "mcap", "convert", str(mcap_path), "-o", str(rrd_path)], check=True,
                   capture_output=True, timeout=120)
    store = rr.chunk.RrdReader(str(rrd_path)).stream().collect()
    comps = {(str(c.entity_path), str(c.component)) for c in store.schema().component_columns()}
    assert ("/imu", "Scalars:scalars") in comps
    assert ("/gps/fix", "GeoPoints:positions") in comps
    tbl = store.reader(index="ros2_timestamp", contents="/imu").to_arrow_table()
    flat = np.asarray(pc.list_flatten(tbl.column("/imu:Scalars:scalars")).to_numpy())
    rows = flat.reshape(tbl.num_rows, -1)
    # the importer's scalars hold the accelerometer values we wrote (in some column order)
    accel = written["imu"]["accel_mps2"]
    for axis in range(3):
        assert any(np.allclose(rows[:, k], accel[: len(rows), axis]) for k in range(rows.shape[1]))
    geo = store.reader(index="ros2_timestamp", contents="/gps/fix").to_arrow_table()
    assert geo.num_rows == 5
