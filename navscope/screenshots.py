"""Headless screenshots of navscope blueprints with Rerun's own viewer.

``python -m navscope.screenshots --out docs/images [--duration S]`` simulates one seeded scenario
per blueprint, replays it with that blueprint, and saves the whole viewer plus every view as PNG
(the README gallery). :func:`render` is what the smoke test uses: it reports, per view, how much of
it shows plotted data, so a view that renders empty fails the test.

Needs a Vulkan driver: on Debian ``apt-get install mesa-vulkan-drivers libvulkan1`` (software
rendering, llvmpipe); ``WGPU_BACKEND=vulkan`` is set here. Map tiles cannot download offline: the
map background stays blank, tracks are still drawn.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# blueprint -> (scenario, duration_s, extra replay args) for the gallery
GALLERY = {
    "overview": ("indoor-walk", 300.0, []),
    "attitude": ("pocket-walk", 300.0, []),
    "pedestrian": ("handheld-walk", 240.0, ["--drop", "/gps/**@30:"]),
    "acquisition": ("acquisition", 40.0, []),
    "vehicle": ("urban-drive", 300.0, []),
}


class ViewerUnavailable(RuntimeError):
    """The headless viewer could not start (no Vulkan driver, no rerun executable)."""


@dataclass
class ViewShot:
    name: str
    view_class: str
    path: Path
    data_fraction: float  # share of pixels that are saturated (plotted data, not grey chrome)


def _viewer_executable() -> str:
    exe = Path(sys.executable).parent / "rerun"
    if exe.exists():
        return str(exe)
    import shutil

    found = shutil.which("rerun")
    if not found:
        raise ViewerUnavailable("the rerun viewer executable (from rerun-sdk) is not on PATH")
    return found


def data_fraction(png_path: Path) -> float:
    """Fraction of pixels whose colour is saturated (max−min channel > 60): plotted lines,
    points and colormapped tensors, as opposed to the grey background, grid and labels."""
    from PIL import Image

    rgb = np.asarray(Image.open(png_path).convert("RGB"), dtype=np.int16)
    sat = rgb.max(axis=2) - rgb.min(axis=2)
    return float(np.mean(sat > 60))


def render(rrd_path: Path, out_dir: Path, stem: str, settle_s: float = 6.0,
           timeout_s: float = 90.0, port: int = 9891) -> tuple[Path, list[ViewShot]]:
    """Open ``rrd_path`` in a headless viewer and save the window and each view as PNG."""
    os.environ.setdefault("WGPU_BACKEND", "vulkan")
    os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.gettempdir())
    from rerun.experimental import ViewerClient

    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        client = ViewerClient.spawn(headless=True, port=port,
                                    executable_path=_viewer_executable())
    except Exception as exc:  # noqa: BLE001 - any start failure means no viewer here
        raise ViewerUnavailable(f"headless viewer did not start: {exc}") from exc
    try:
        return _capture(client, rrd_path, out_dir, stem, settle_s, timeout_s)
    except TimeoutError as exc:
        raise ViewerUnavailable(f"the headless viewer did not answer in time: {exc}") from exc
    finally:
        _stop(client)


def _capture(client, rrd_path, out_dir, stem, settle_s, timeout_s):
    try:
        client.open(str(rrd_path))
    except ConnectionError as exc:  # the viewer died on start (e.g. no Vulkan adapter)
        raise ViewerUnavailable(f"the headless viewer is gone (no graphics adapter?): {exc}") \
            from exc
    deadline = time.monotonic() + timeout_s
    state = client.get_state()
    while (state.loading or not state.views) and time.monotonic() < deadline:
        time.sleep(0.5)
        state = client.get_state()
    time.sleep(settle_s)
    state = client.get_state()
    whole = out_dir / f"{stem}.png"
    client.save_screenshot(str(whole))
    shots = []
    for i, view in enumerate(state.views):
        path = out_dir / f"{stem}-view{i}.png"
        try:
            client.save_screenshot(str(path), view_id=view.view_id)
        except ConnectionError:  # a view in an inactive tab is not drawn: nothing to capture
            continue
        shots.append(ViewShot(view.name, view.view_class, path, data_fraction(path)))
    return whole, shots


def _stop(client) -> None:
    for name in ("shutdown", "close", "kill"):
        fn = getattr(client, name, None)
        if callable(fn):
            try:
                fn()
                return
            except Exception:  # noqa: BLE001, S110 - best effort on the way out
                pass


def gallery(out_dir: Path, duration_scale: float = 1.0) -> dict[str, Path]:
    """Simulate, replay and screenshot every blueprint; returns blueprint -> PNG."""
    from navscope.cli import main as cli

    out: dict[str, Path] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, (scenario, duration, extra)) in enumerate(GALLERY.items()):
            mcap, rrd = Path(tmp) / f"{name}.mcap", Path(tmp) / f"{name}.rrd"
            args = ["simulate", scenario, "-o", str(mcap), "--seed", "1", "--duration",
                    str(duration * duration_scale)]
            if scenario == "acquisition":
                args += ["--set", "scenario.if_duration_s=0.05", "--set", "scenario.if_start_s=20"]
            if cli(args) != 0 or cli(["replay", str(mcap), "--save", str(rrd), "--blueprint",
                                      name, *extra]) != 0:
                raise RuntimeError(f"could not build the {name} recording")
            whole, shots = render(rrd, out_dir, name, port=9891 + k)
            out[name] = whole
            for s in shots:
                print(f"{name:<12} {s.view_class:<12} {s.name:<32} "
                      f"data {100 * s.data_fraction:5.2f} %")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/images", type=Path)
    ap.add_argument("--duration-scale", type=float, default=1.0)
    args = ap.parse_args()
    for name, path in gallery(args.out, args.duration_scale).items():
        print(f"{name}: {path}")


if __name__ == "__main__":
    main()
