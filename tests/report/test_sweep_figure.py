"""summary.png: one y-range per row of panels, so two candidates 0.002 apart do not fill an axis, and each
candidate's 95% CI over its seeds as bars."""

from matplotlib.container import ErrorbarContainer

from blrhac_rl.report.figures import pyplot
from blrhac_rl.report.sweep import SweepPoint, sweep_axes
from blrhac_rl.studies.sweep import seed_interval


def test_panels_of_a_row_share_their_y_range_and_candidates_with_seeds_have_intervals():
    low, high = seed_interval([0.90, 0.91, 0.92])
    points = [
        SweepPoint("small stationary", "eval", "blrhac", "adapt.lr=5", 0.910, True, low, high),
        SweepPoint("small stationary", "eval", "blrhac", "adapt.lr=10", 0.908, False, low - 0.002, high - 0.002),
        SweepPoint("small stationary", "test", "blrhac", "adapt.lr=5", 0.60, False),
        SweepPoint("small nonstationary", "eval", "linear", "adapt.lr=5", 0.30, True),
    ]
    fig = sweep_axes(points, "sweep")
    axes = fig.axes
    try:
        assert len(axes) == 4 and not axes[3].get_visible()  # 2 rows x 2 splits; no nonstationary test panel
        assert axes[0].get_ylim() == axes[1].get_ylim()  # one y-range per row: the 0.002 gap is small beside 0.6
        assert axes[0].get_ylim()[0] < 0.6 < 0.91 < axes[0].get_ylim()[1]
        assert axes[2].get_ylim() != axes[0].get_ylim()  # another row, its own range
        assert any(isinstance(c, ErrorbarContainer) for c in axes[0].containers)  # the seeds' CI
        assert not any(isinstance(c, ErrorbarContainer) for c in axes[1].containers)  # one seed: no bar
        assert seed_interval([0.5])[0] != seed_interval([0.5])[0]  # nan: nothing to draw
    finally:
        pyplot().close(fig)
