"""The figures drawn in a second process (fwmav_cosim.figures, what the CLI does) are the
figures drawn in this one; when that process cannot draw, this one does."""
import pytest
from conftest import load_fixture_builder

from fwmav_cosim.figures import FigureProcess
from fwmav_cosim.master import run_scenario
from fwmav_cosim.results import write_results
from fwmav_cosim.scenario import load_scenario

builder = load_fixture_builder()
toy_fmus = builder.toy_fmus


@pytest.fixture(scope="module")
def result(toy_fmus, tmp_path_factory):
    run = run_scenario(load_scenario(builder.write_scenario(tmp_path_factory.mktemp("fig"),
                                                            toy_fmus, stop_time=0.5)))
    assert run.status == "completed"
    return run


def test_a_figure_process_draws_the_same_pngs(result, tmp_path):
    here = write_results(result, tmp_path / "here")
    there = tmp_path / "there"
    there.mkdir()
    assert FigureProcess().draw(result, there)          # drawn there, not by the fallback
    for name in ("controls.png", "tracking.png"):
        assert (there / name).read_bytes() == (here / name).read_bytes(), name


def test_a_dead_figure_process_leaves_the_drawing_to_this_one(result, tmp_path):
    figures = FigureProcess()
    figures.close()                      # killed before it drew anything
    target = write_results(result, tmp_path, figures=figures)
    for name in ("controls.png", "tracking.png"):
        assert (target / name).stat().st_size > 1000, name
