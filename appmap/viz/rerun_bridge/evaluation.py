"""An evaluation's curves as a Rerun recording (``appmap evaluate --rrd``)."""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

__all__ = ["send_evaluation"]


def send_evaluation(series: dict[str, tuple[np.ndarray, np.ndarray]], path: str) -> None:
    """Write an evaluation's curves to a recording: each curve a time series over a ``point``
    sequence (its x values, e.g. the swept parameter, logged beside it as ``<curve>/x``)."""
    rec = rr.RecordingStream("appmap-evaluation")
    rec.set_sinks(rr.FileSink(path),
                  default_blueprint=rrb.Blueprint(rrb.TimeSeriesView(name="Evaluation",
                                                                     origin="/")))
    for name, (x, y) in sorted(series.items()):
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        index = [rr.TimeColumn("point", sequence=np.arange(len(y), dtype=np.int64))]
        rr.send_columns(name, indexes=index, columns=rr.Scalars.columns(scalars=y), recording=rec)
        rr.send_columns(f"{name}/x", indexes=index, columns=rr.Scalars.columns(scalars=x),
                        recording=rec)
    rec.flush()
    rec.disconnect()
