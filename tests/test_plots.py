"""The figures of a results folder: what they show and that nothing is cut off."""

from __future__ import annotations

import pytest

from dilic.agents.results import plots
from dilic.agents.services.simulate import simulate

from .conftest import experiment


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "three"
    exp = experiment("iterations=4", "T=1.0", 'trial_length={kind="uniform", low=0.5, high=1.0}',
                     "agents=[{id=1, offset=[0.1, 0.1]}, {id=2, offset=[0.2, 0.2]}, {id=3, offset=[0.0, 0.3]}]",
                     "edges=[[1, 2], [2, 3]]")
    simulate(experiment=exp, out=out)
    return out


def test_render_takes_a_folder_path_and_writes_every_figure(folder):
    written = plots.render(folder)  # a Path, as a script would pass it
    names = {p.name for p in written}
    for stem in ("error_per_iteration", "trial_lengths", "gamma_agent1", "gamma_agent3", "torque_agent2"):
        assert {f"{stem}.png", f"{stem}.pdf"} <= names


def test_the_figures_label_their_axes_inside_the_figure_with_whole_iterations(folder, monkeypatch):
    figs = {}
    real = plots._save

    def keep(fig, out, name):
        figs[name] = fig
        fig.canvas.draw()
        box = fig.bbox
        for ax in fig.axes:
            for label in (ax.xaxis.label, ax.yaxis.label, ax.title):
                e = label.get_window_extent()
                assert box.x0 - 1 <= e.x0 and e.x1 <= box.x1 + 1 and box.y0 - 1 <= e.y0 and e.y1 <= box.y1 + 1, \
                    f"{name}: '{label.get_text()}' is cut off"
        return real(fig, out, name)

    monkeypatch.setattr(plots, "_save", keep)
    plots.render(folder)
    err = figs["error_per_iteration"].axes[0]
    assert "rms" in err.get_ylabel() and err.get_yscale() == "log"  # the summary table's measure
    for name in ("error_per_iteration", "trial_lengths"):
        ticks = figs[name].axes[0].get_xticks()
        assert all(float(t).is_integer() for t in ticks), (name, ticks)
    assert figs["gamma_agent1"].axes[0].get_yscale() == "log"


def test_trial_lengths_legend_shows_each_kind_in_its_bars_colour_and_gamma_axis_starts_at_the_errors(tmp_path,
                                                                                                    monkeypatch):
    from matplotlib.colors import to_rgba

    out = tmp_path / "stops"
    # joint speeds limited to 0.56 rad/s: trial 2 ends on a safety stop, the others complete
    simulate(experiment=experiment("iterations=6", "T=2.0", 'trial_length={kind="fixed"}', "arm.qd_max=[0.56, 0.56]"),
             out=out)
    figs = {}
    monkeypatch.setattr(plots, "_save", lambda fig, out, name: figs.setdefault(name, fig) and [])
    plots.render(out)
    ax = figs["trial_lengths"].axes[0]
    bars = {to_rgba(p.get_facecolor()) for p in ax.patches}
    legend = {t.get_text(): to_rgba(h.get_facecolor()) for t, h in zip(ax.get_legend().get_texts(),
                                                                          ax.get_legend().legend_handles)
              if hasattr(h, "get_facecolor")}
    assert set(legend) == {"complete", "ended early: safety stop"}, legend
    assert set(legend.values()) <= bars and len(set(legend.values())) == len(legend), (legend, bars)
    g = figs["gamma_agent1"].axes[0]
    assert g.get_ylim()[0] > 1e-9, g.get_ylim()  # not stretched to gamma(0) = 0's 1e-15
