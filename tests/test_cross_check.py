"""Reference results in the FMI cross-check layout (fwmav_cosim/cross_check.py, the
``cross-check`` subcommand), on the project's FMUs (skipped if they are not built).

The tolerance of the fmpy comparison is zero: fmpy and our master step the same
deterministic FMU with the same inputs at the same communication points (t_k = start +
k * StepSize, computed the same way), and the ``_in.csv`` gives each input exactly at every
point (a row there, so fmpy's linear interpolation has weight 1 on it; at a step the
repeated stamp, after which fmpy takes the second value), and both CSVs are written with
every digit. Any difference would mean the two hosts drive the FMU differently.
"""

import warnings
from pathlib import Path

import fmpy
import fmpy.util
import numpy as np
import pytest
from fmpy.cross_check.validate_vendor_repo import validate_test_fmu
from fmpy.util import read_csv, read_ref_opt_file

from fwmav_cosim import cross_check
from fwmav_cosim.cli import main
from fwmav_cosim.master import run_scenario
from fwmav_cosim.scenario import load_scenario, with_overrides

FMU_DIR = Path(__file__).resolve().parent.parent / "fmus"
MODELS = ["FwmavPlant", "FwmavController", "SpeedReference"]
VERSIONS = (2, 3)

missing = [str(cross_check.fmu_file(FMU_DIR, v, m)) for v in VERSIONS for m in MODELS
           if not cross_check.fmu_file(FMU_DIR, v, m).is_file()]
pytestmark = pytest.mark.skipif(bool(missing), reason=f"FMUs not built: {', '.join(missing)}; "
                                                      "run python build.py")


@pytest.fixture(scope="module")
def layout(tmp_path_factory):
    """The layout of MODELS for both FMI versions, written once by the CLI."""
    dest = tmp_path_factory.mktemp("cross-check")
    argv = ["cross-check", "--dest", str(dest), "--fmu-dir", str(FMU_DIR)]
    for model in MODELS:
        argv += ["--model", model]
    assert main(argv) == 0
    return dest


def _folder(layout, version, model):
    return cross_check.model_folder(layout, version, model)


CASES = [(v, m) for v in VERSIONS for m in MODELS]


def test_layout_paths(layout):
    version = cross_check.package_version()
    assert (layout / "2.0/cs/linux64/fwmav-cosim" / version / "FwmavPlant/FwmavPlant.fmu").is_file()
    assert (layout / "3.0/cs/x86_64-linux/fwmav-cosim" / version / "FwmavController"
            / "FwmavController_in.csv").is_file()
    files = {p.name for p in _folder(layout, 2, "SpeedReference").iterdir()}
    assert files == {"SpeedReference.fmu", "SpeedReference_ref.csv", "SpeedReference_ref.opt",
                     "ReadMe.md"}                       # no inputs: no _in.csv


@pytest.mark.parametrize("version,model", CASES)
def test_validate_test_fmu_finds_no_problem(layout, version, model):
    assert validate_test_fmu(str(_folder(layout, version, model))) == []


@pytest.mark.parametrize("version,model", CASES)
def test_fmpy_reproduces_the_reference_exactly(layout, version, model):
    folder = _folder(layout, version, model)
    opt = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    inputs = folder / f"{model}_in.csv"
    result = fmpy.simulate_fmu(str(folder / f"{model}.fmu"), start_time=opt["StartTime"],
                               stop_time=opt["StopTime"], output_interval=opt["StepSize"],
                               input=read_csv(str(inputs)) if inputs.is_file() else None)
    ref = read_csv(str(folder / f"{model}_ref.csv"))
    assert len(result) == len(ref)
    for name in ref.dtype.names:
        np.testing.assert_array_equal(result[name], ref[name], err_msg=f"{model}: {name}")


@pytest.mark.parametrize("model,exact", [("FwmavController", True), ("FwmavPlant", False)])
def test_fmi3_event_mode_result_compares(layout, tmp_path, model, exact):
    """fmpy with Event Mode and early return records two rows at each event; the comparison
    takes the first (before the event, as our master records). The controller acts in Event
    Mode with the same outcome, exactly; the plant's steps are split at its crossings, which
    moves its outputs by about 1e-6 relative, within the default tolerance."""
    folder = _folder(layout, 3, model)
    opt = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    result = fmpy.simulate_fmu(str(folder / f"{model}.fmu"), stop_time=opt["StopTime"],
                               output_interval=opt["StepSize"], use_event_mode=True,
                               early_return_allowed=True,
                               input=read_csv(str(folder / f"{model}_in.csv")))
    path = tmp_path / "result.csv"
    fmpy.util.write_csv(str(path), result)
    comparison = cross_check.compare_result(path, folder)
    assert comparison.interpolated and comparison.ok
    worst = comparison.worst()
    assert (worst.max_abs == 0) if exact else (0 < worst.rel < 1e-5)


def test_inputs_step_where_they_should(layout):
    """The plant's f and wind_x step once each, at a communication point (a repeated time
    stamp); the other inputs are constant."""
    names, table = cross_check.read_table(_folder(layout, 2, "FwmavPlant") / "FwmavPlant_in.csv")
    t = table[:, 0]
    repeated = t[1:][np.diff(t) == 0]
    assert list(repeated) == [at for at, _ in cross_check.PLANT_STEPS.values()]
    for name, (at, size) in cross_check.PLANT_STEPS.items():
        column = table[:, names.index(name)]
        assert column[-1] - column[0] == pytest.approx(size)
        assert np.count_nonzero(np.diff(column)) == 1
    for name in ("phi0", "alpha0", "wind_z"):
        assert np.ptp(table[:, names.index(name)]) == 0


def test_controller_reference_is_the_closed_loop_run(layout):
    """Our single-FMU driver, fed the recorded trajectory, gives the controller outputs of
    the closed-loop run it was recorded from, bit for bit."""
    scenario = load_scenario(cross_check.CONTROLLER_SCENARIO, fmu_dir=[FMU_DIR],
                             set_values=[f"reference.profile={cross_check.CONTROLLER_PROFILE}"],
                             fmu_kind="python")
    run = run_scenario(with_overrides(scenario, stepping="fixed", step=1e-3, stop_time=1.0))
    names, ref = cross_check.read_table(_folder(layout, 2, "FwmavController")
                                        / "FwmavController_ref.csv")
    for name in ("f", "phi0", "alpha0", "chi_ref"):
        np.testing.assert_array_equal(ref[:, names.index(name)], run.column(f"controller.{name}"))
    assert np.ptp(ref[:, names.index("f")]) > 0.01           # the controller acted


def _compare(result, folder, *extra):
    return main(["cross-check", "--compare", str(result), "--model-dir", str(folder), *extra])


def test_compare_passes_on_the_reference(layout, capsys):
    folder = _folder(layout, 3, "FwmavPlant")
    assert _compare(folder / "FwmavPlant_ref.csv", folder) == 0
    assert "PASS" in capsys.readouterr().out


def _perturbed(folder, model, tmp_path, column, row, delta):
    """A copy of the reference with fmpy's quoted header and one value changed."""
    names, data = cross_check.read_table(folder / f"{model}_ref.csv")
    data[row, names.index(column)] += delta
    path = tmp_path / "result.csv"
    np.savetxt(path, data, delimiter=",", header=",".join(f'"{n}"' for n in names),
               comments="", fmt="%.17g")
    return path, data[row, 0]


def test_compare_fails_on_a_perturbed_copy_naming_column_and_time(layout, tmp_path, capsys):
    folder = _folder(layout, 2, "FwmavPlant")
    path, t = _perturbed(folder, "FwmavPlant", tmp_path, "vx", 700, 1e-3)
    assert _compare(path, folder) == 1
    verdict = capsys.readouterr().out.strip().splitlines()[-1]
    assert verdict.startswith("FAIL") and "column 'vx'" in verdict and f"t = {t:.6g} s" in verdict
    assert _compare(path, folder, "--atol", "2e-3") == 0       # within a looser tolerance


def test_compare_with_a_missing_column_is_a_usage_error(layout, tmp_path, capsys):
    folder = _folder(layout, 2, "FwmavController")
    names, data = cross_check.read_table(folder / "FwmavController_ref.csv")
    keep = [i for i, n in enumerate(names) if n != "phi0"]
    path = tmp_path / "result.csv"
    np.savetxt(path, data[:, keep], delimiter=",", header=",".join(names[i] for i in keep),
               comments="", fmt="%.17g")
    assert _compare(path, folder) == 2
    assert "no column 'phi0'" in capsys.readouterr().err


@pytest.mark.parametrize("make,expected", [
    (lambda names, data: (names, data[::-1]), "goes back in time"),
    (lambda names, data: (names, data[:0]), "a header and no rows"),
    (lambda names, data: ([], data[:0]), "empty: a CSV with a header and rows is expected"),
])
def test_compare_refuses_a_result_it_cannot_compare_naming_why(layout, tmp_path, capsys,
                                                                make, expected):
    """Rows out of time order were interpolated into a FAIL; an empty file said "cannot
    read it: " and nothing more; a header alone leaked numpy's warning."""
    folder = _folder(layout, 2, "FwmavPlant")
    names, data = make(*cross_check.read_table(folder / "FwmavPlant_ref.csv"))
    path = tmp_path / "result.csv"
    path.write_text((",".join(names) + "\n" if names else "")
                    + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in data))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _compare(path, folder) == 2
    assert expected in capsys.readouterr().err


@pytest.mark.parametrize("option", ["--rtol", "--atol"])
def test_an_infinite_tolerance_is_refused(layout, option, capsys):
    """It let every comparison pass."""
    folder = _folder(layout, 2, "FwmavPlant")
    with pytest.raises(SystemExit) as stop:
        _compare(folder / "FwmavPlant_ref.csv", folder, option, "inf")
    assert stop.value.code == 2 and "'inf': must be finite and >= 0" in capsys.readouterr().err


def test_compare_accepts_our_master_results_csv(layout, tmp_path):
    """results.csv of 'run' names its columns ``plant.vx [m/s]`` (time ``time [s]``): the
    comparison finds them by name."""
    folder = _folder(layout, 2, "FwmavPlant")
    names, data = cross_check.read_table(folder / "FwmavPlant_ref.csv")
    path = tmp_path / "results.csv"
    np.savetxt(path, data, delimiter=",", comments="", fmt="%.17g",
               header=",".join(["time [s]"] + [f"plant.{n} [1]" for n in names[1:]]))
    comparison = cross_check.compare_result(path, folder)
    assert comparison.ok and not comparison.interpolated


def test_missing_fmus_and_options_are_usage_errors(tmp_path, capsys):
    assert main(["cross-check", "--dest", str(tmp_path / "out"), "--fmu-dir",
                 str(tmp_path)]) == 2
    assert "no FMI 2.0 build of FwmavPlant" in capsys.readouterr().err
    assert main(["cross-check", "--compare", str(tmp_path / "r.csv")]) == 2
    assert "--compare needs --model-dir" in capsys.readouterr().err
    assert main(["cross-check", "--compare", str(tmp_path / "r.csv"), "--model-dir",
                 str(tmp_path)]) == 2
    assert "not a model folder" in capsys.readouterr().err
