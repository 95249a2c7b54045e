"""A big log's report: the figures are drawn from thinned copies (the same points figures.py draws)
and the log's arrays are released before matplotlib is loaded (``report.write_report``)."""
import weakref

import numpy as np
import pytest

from uav_prognosis import figures
from uav_prognosis.report import FIGURE_POINTS, thin_figures


@pytest.mark.parametrize("n", [1, 7, FIGURE_POINTS - 1, FIGURE_POINTS, 2 * FIGURE_POINTS - 1, 2 * FIGURE_POINTS,
                               2 * FIGURE_POINTS + 1, 12_345, 99_999, 1_000_003])
def test_thinned_arrays_are_the_points_the_figures_draw(n):
    t = np.cumsum(np.random.default_rng(n).uniform(0.001, 0.02, n))
    y = np.sin(t).astype(np.float32)
    fig = {"t_s": t, "current_a": -t, "voltage_v": t + 1, "voltage_est_v": t + 2, "soc_for_fig8": y,
           "soc_est_primary": y, "soc_curves": {"a": y, "b": t}, "predictions": [], "pos_m": None}
    th = thin_figures(fig)
    assert th["t_max_s"] == float(np.nanmax(t))
    assert len(th["t_s"]) <= max(n, 2 * FIGURE_POINTS)
    for k in ("t_s", "current_a", "voltage_v", "voltage_est_v", "soc_for_fig8", "soc_est_primary"):
        (a,), (b,) = figures._dec(fig[k]), figures._dec(th[k])
        assert a.dtype == b.dtype and np.array_equal(a, b), k
    for k in ("a", "b"):
        assert np.array_equal(figures._dec(fig["t_s"], fig["soc_curves"][k])[1],
                              figures._dec(th["t_s"], th["soc_curves"][k])[1])
    assert th["pos_m"] is None and fig["t_s"] is t  # (the caller's dict is not changed)


def test_the_log_is_released_before_the_figures(tmp_path, monkeypatch):
    """replay's report holds the only references to the log and the run; write_report lets go of them
    once timeseries.csv, the page and the bag are written, before the figures."""
    import argparse

    from uav_prognosis.log_replay import prepare, replay_log
    from uav_prognosis.logs.synthetic import synthetic_flight
    from uav_prognosis.report import write_report
    from uav_prognosis.run_report import replay_report
    log = synthetic_flight(300, 10)
    cfg, soc0, _, _ = prepare(log, argparse.Namespace(config=None, capacity_ah=None, cells=None, chemistry=None,
                                                      initial_soc=None, svt_v_per_cell=None, threshold_soc=None))
    run, s = replay_log(log, cfg, soc0)
    alive = {}
    refs = {"t_s": weakref.ref(log.t_s), "soc": weakref.ref(run.soc), "v_est": weakref.ref(run.v_est)}
    drawn = figures.write_all

    def write_all(out, **kw):
        alive.update({k: r() is not None for k, r in refs.items()})
        return drawn(out, **kw)

    monkeypatch.setattr(figures, "write_all", write_all)
    report = replay_report(log, cfg, run, s)
    del log, run
    write_report(tmp_path / "out", report)
    assert alive == {"t_s": False, "soc": False, "v_est": False}
    assert len(list((tmp_path / "out").glob("fig*.png"))) >= 8
    assert (tmp_path / "out" / "results" / "results.mcap").exists()



def test_the_figures_and_the_report_thin_alike():
    from uav_prognosis.report import FIGURE_POINTS as REPORT_POINTS
    assert figures.MAX_POINTS == REPORT_POINTS
