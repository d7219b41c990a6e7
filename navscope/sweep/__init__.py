"""Monte-Carlo sweeps and fleet evaluation: ``navscope sweep SPEC.toml`` (docs/sweeps.md).

:mod:`~navscope.sweep.spec` reads the grid, :mod:`~navscope.sweep.runner` runs one point and
drives a whole sweep, :mod:`~navscope.sweep.backends` runs points on a process pool or a Dask
cluster, :mod:`~navscope.sweep.report` writes the table, the summary ``.rrd`` and the report,
:mod:`~navscope.sweep.experiments` holds the Monte-Carlo functions of the thesis's figures.
"""

from navscope.sweep.spec import Point, Spec, Target, load_spec

__all__ = ["Point", "Spec", "Target", "load_spec", "sweep"]


def sweep(spec: Spec, out: str, backend, on_row=None) -> dict:
    """Run ``spec`` on ``backend`` into ``out`` and write the outputs; returns
    :func:`navscope.sweep.report.write_outputs`'s result plus ``rows`` and ``run``."""
    from navscope.sweep.report import write_outputs
    from navscope.sweep.runner import run_sweep
    from navscope.sweep.storage import Store

    store = Store(out)
    store.makedirs()
    store.write_atomic("spec.toml", spec.path.read_bytes())
    run = run_sweep(spec.points, out, backend, on_row)
    info = {"computed": run.computed, "elapsed_s": run.elapsed_s,
            "backend": backend.describe()}
    result = write_outputs(spec, run.rows, out, info)
    result.update(rows=run.rows, run=run)
    return result
