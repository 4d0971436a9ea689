"""Issue 18, "a user's day with the CLI": one test (at least) per point, each failing
without its fix. Toy FMUs where the point is the orchestrator's; the real ones where it is
the project's FMUs (ranges, record_step, the SSP's units)."""

import ast
import dataclasses
import inspect
import json
import time
import tomllib
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from conftest import load_fixture_builder

from fwmav_cosim import cli
from fwmav_cosim.cli import main
from fwmav_cosim.master import run_scenario
from fwmav_cosim.metrics import tracking_metrics
from fwmav_cosim.results import write_results
from fwmav_cosim.scenario import load_scenario, with_overrides

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = ROOT / "fmus"
builder = load_fixture_builder()
toy_fmus = builder.toy_fmus
real_fmus = pytest.mark.skipif(not (FMU_DIR / "FwmavPlant.fmu").is_file(),
                               reason="fmus/ not built (run build.py first)")


def _toy(tmp_path, toy_fmus, **kwargs):
    return builder.write_scenario(tmp_path, toy_fmus, **kwargs)


# 1 -------------------------------------------------------------------------------------

def test_failed_rerun_leaves_no_file_of_the_earlier_run(toy_fmus, tmp_path):
    path = _toy(tmp_path, toy_fmus, stop_time=0.2, step=1e-2)
    first = run_scenario(load_scenario(path))
    folder = write_results(first, tmp_path / "out")
    assert (folder / "tracking.png").is_file() and (folder / "controls.png").is_file()
    # a rerun that fails at its first step: one sample, no figures of its own
    failed = dataclasses.replace(first, time=first.time[:1], data=first.data[:1],
                                 status="failed", message="plant: doStep refused",
                                 events=None)
    write_results(failed, tmp_path / "out")
    assert sorted(p.name for p in folder.iterdir()) == ["results.csv", "summary.json"]
    assert json.loads((folder / "summary.json").read_text())["status"] == "failed"


# 2 -------------------------------------------------------------------------------------

def test_fmu_option_flies_that_fmu_and_summary_says_so(toy_fmus, tmp_path, capsys):
    path = _toy(tmp_path, toy_fmus, stop_time=0.2, step=1e-2)
    mine = builder.copy_as(toy_fmus, tmp_path / "my_fmus", {"controller": "MyCtl.fmu"})
    out = tmp_path / "out"
    code = main(["run", str(path), "--out", str(out), "--no-plots", "--quiet",
                 "--fmu", f"controller={mine / 'MyCtl.fmu'}", "--set", "plant.u_start=0.05"])
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "toy" / "summary.json").read_text())
    assert summary["fmus"]["controller"]["path"] == str((mine / "MyCtl.fmu").resolve())
    assert summary["command_line"] == {"fmu": {"controller": str((mine / "MyCtl.fmu").resolve())},
                                       "set": {"plant.u_start": 0.05}}
    header = (out / "toy" / "results.csv").read_text().splitlines()
    columns = [c.split(" [")[0] for c in header[0].split(",")]
    assert float(header[1].split(",")[columns.index("plant.u")]) == 0.05


def test_montecarlo_takes_fmu_and_set_and_says_so(toy_fmus, tmp_path, capsys):
    body = '[montecarlo]\nruns = 2\n[montecarlo.parameters]\n"plant.u_start" = ' \
           '{ dist = "uniform", low = 0.0, high = 0.01 }\n'
    path = _toy(tmp_path, toy_fmus, stop_time=0.1, step=1e-2, body=body)
    mine = builder.copy_as(toy_fmus, tmp_path / "my_fmus", {"controller": "MyCtl.fmu"})
    out = tmp_path / "mc"
    assert main(["montecarlo", str(path), "--workers", "1", "--out", str(out), "--quiet",
                 "--no-plots", "--fmu", f"controller={mine / 'MyCtl.fmu'}",
                 "--set", "plant.w_start=0.01"]) == 0, capsys.readouterr().err
    summary = json.loads((out / "toy_montecarlo" / "summary.json").read_text())
    assert summary["fmus"]["controller"] == str((mine / "MyCtl.fmu").resolve())
    assert summary["command_line"]["set"] == {"plant.w_start": 0.01}


@pytest.mark.parametrize("option, expected", [
    (["--fmu", "contrler=x.fmu"], "unknown role 'contrler' (did you mean 'controller'?)"),
    (["--set", "plant.u_strat=1"], "--set plant.u_strat = 1: unknown variable 'plant.u_strat'"),
    (["--set", "plant.u_start=abc"], "--set plant.u_start = 'abc': 'plant.u_start' is declared Real"),
    (["--set", "plnt.u_start=1"], "unknown role 'plnt' (did you mean 'plant'?)"),
    (["--set", "plant.u_start"], "--set 'plant.u_start': must be ROLE.VARIABLE=VALUE"),
    (["--set", "u_start=1e-3"], "--set 'u_start=1e-3': name the role too, as ROLE.VARIABLE=VALUE, "
                                "e.g. --set plant.u_start=1e-3 (roles: "),
    (["--fmu", "controller"], "--fmu 'controller': must be ROLE=PATH"),
])
def test_fmu_and_set_are_checked_like_the_file(toy_fmus, tmp_path, capsys, option, expected):
    path = _toy(tmp_path, toy_fmus, stop_time=0.2, step=1e-2)
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"] + option) == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_fmu_dir_that_supplies_nothing_is_a_warning(toy_fmus, tmp_path, capsys):
    path = _toy(tmp_path, toy_fmus, stop_time=0.1, step=1e-2)
    (tmp_path / "empty").mkdir()
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--no-plots",
                 "--fmu-dir", str(tmp_path / "empty")]) == 0
    assert "none of the scenario's FMU files" in capsys.readouterr().err


# 3, 5 ----------------------------------------------------------------------------------

NO_FILE_SCRIPT = '''
import json
from pathlib import Path
from pythonfmu import Fmi2Slave

class NeedsAFile(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        json.loads((Path(self.resources) / "gains.json").read_text())

    def do_step(self, current_time, step_size):
        return True
'''


def test_package_controller_names_the_missing_project_file(tmp_path, capsys):
    script = tmp_path / "NeedsAFile.py"
    script.write_text(NO_FILE_SCRIPT)
    assert main(["package-controller", str(script), "--dest", str(tmp_path / "dest")]) == 2
    err = capsys.readouterr().err
    assert "gains.json" in err and "--project-file" in err and "self.resources" in err
    assert not (tmp_path / "dest").exists() or not list((tmp_path / "dest").iterdir())


def test_failed_package_controller_writes_no_fmu(tmp_path, capsys):
    script = ROOT / "tests" / "orchestrator_fixtures" / "toy_bad_controller.py"
    dest = tmp_path / "dest"
    assert main(["package-controller", str(script), "--dest", str(dest)]) == 1
    out = capsys.readouterr()
    assert "does NOT honour" in out.out and "nothing written" in out.err
    assert not dest.exists() or list(dest.iterdir()) == []


# 4 -------------------------------------------------------------------------------------

@real_fmus
@pytest.mark.parametrize("value", ["1e3", "-0.001"])
def test_mass_outside_its_range_is_refused_before_the_run(tmp_path, capsys, value):
    out = tmp_path / "out"
    assert main(["run", "speed_profile", "--out", str(out), "--set", f"plant.mass={value}",
                 "--fmu-dir", str(FMU_DIR)]) == 2
    err = capsys.readouterr().err
    assert f"--set plant.mass = {float(value)!r}: plant.mass is outside its range " \
           "[0.000412, 0.006592] kg" in err
    assert "vehicle.toml" not in err and "Traceback" not in err and not out.exists()


@real_fmus
def test_scenario_start_and_perturb_outside_the_range_are_refused(tmp_path):
    from fwmav_cosim.errors import ScenarioError
    from fwmav_cosim.master import prepare
    text = (ROOT / "fwmav_cosim" / "scenarios" / "speed_profile.toml").read_text()
    text = text.replace("../../fmus/", FMU_DIR.as_posix() + "/")
    path = tmp_path / "sp.toml"
    path.write_text(text + "\n[fmus.plant.perturb]\nu_start = 20.0\n")
    with pytest.raises(ScenarioError, match=r"fmus\.plant\.perturb\.u_start = 20\.0: the start "
                                            r"value = 19\.99\d*: plant\.u_start is outside its "
                                            r"range \[-10\.0, 10\.0\] m/s"):
        prepare(load_scenario(path))


# 6 -------------------------------------------------------------------------------------

@real_fmus
def test_metrics_do_not_depend_on_record_step():
    scenario = load_scenario("speed_profile", fmu_dir=FMU_DIR)
    plain = tracking_metrics(run_scenario(scenario))
    recorded = run_scenario(with_overrides(scenario, record_step=1e-3))
    assert len(recorded.time) > 10 * np.count_nonzero(recorded.events)   # really recorded
    within = tracking_metrics(recorded)
    assert plain["n_samples"] == within["n_samples"] > 800
    for key in ("max_abs_vx_error", "rms_vx_error", "max_abs_vz", "rms_vz",
                "max_abs_chi_error_deg", "rms_chi_error_deg"):
        assert abs(plain[key] - within[key]) <= 1e-9, key


# 7 -------------------------------------------------------------------------------------

def test_montecarlo_without_a_montecarlo_table_is_refused(toy_fmus, tmp_path, capsys):
    path = _toy(tmp_path, toy_fmus, stop_time=0.2, step=1e-2)
    assert main(["montecarlo", str(path), "--runs", "4", "--out", str(tmp_path / "mc")]) == 2
    assert "no [montecarlo] table" in capsys.readouterr().err
    assert not (tmp_path / "mc").exists()


def test_metrics_from_a_single_sample_warn(toy_fmus, tmp_path, capsys):
    path = _toy(tmp_path, toy_fmus, stop_time=1.0, step=1e-2)
    m = tracking_metrics(run_scenario(load_scenario(path)))
    assert m["n_samples"] == 1 and "single wingbeat-mean sample" in m["warning"]
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--no-plots"]) == 0
    assert "warning: the tracking metrics come from a single" in capsys.readouterr().err


def test_a_run_too_short_for_the_metrics_says_so(toy_fmus, tmp_path, capsys):
    """Before: no metrics and no word from run; metrics blamed the columns, which are in the
    file ("no tracking metrics: plant wingbeat means (...)")."""
    path = _toy(tmp_path, toy_fmus, stop_time=0.5, step=1e-2)
    m = tracking_metrics(run_scenario(load_scenario(path)))
    assert m["n_samples"] == 0 and m["max_abs_vx_error"] is None
    assert "no wingbeat-mean sample at t >= 1 s" in m["warning"]
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--no-plots"]) == 0
    assert "warning: no tracking metrics: the run has no wingbeat-mean sample at t >= 1 s " \
           "(they count from 1 s after the start; its last is at t = 0.5 s)" \
        in capsys.readouterr().err


# 8 -------------------------------------------------------------------------------------

def test_unreachable_scheduler_fails_within_the_timeout(toy_fmus, tmp_path, capsys):
    body = '[montecarlo]\nruns = 2\n[montecarlo.parameters]\n"plant.u_start" = ' \
           '{ dist = "uniform", low = 0.0, high = 0.01 }\n'
    path = _toy(tmp_path, toy_fmus, stop_time=0.2, step=1e-2, body=body)
    t0 = time.perf_counter()
    assert main(["montecarlo", str(path), "--scheduler", "tcp://127.0.0.1:9",
                 "--scheduler-timeout", "1", "--out", str(tmp_path / "mc"), "--quiet"]) == 2
    assert time.perf_counter() - t0 < 15
    assert "within 1 s (--scheduler-timeout)" in capsys.readouterr().err


@real_fmus
def test_evaluate_takes_the_cluster_options_of_the_campaigns(tmp_path, capsys):
    """evaluate listed --tls-* and --scheduler-timeout but refused the first ("not supported
    yet") and ignored the second."""
    controller = str(FMU_DIR / "FwmavController.fmu")
    t0 = time.perf_counter()
    assert main(["evaluate", controller, "--quick", "--scheduler", "tcp://127.0.0.1:9",
                 "--scheduler-timeout", "1", "--out", str(tmp_path / "ev"), "--quiet"]) == 2
    assert time.perf_counter() - t0 < 15
    assert "within 1 s (--scheduler-timeout)" in capsys.readouterr().err
    assert main(["evaluate", controller, "--quick", "--tls-cert", "x.pem", "--out",
                 str(tmp_path / "ev"), "--quiet"]) == 2
    assert "--tls-cert needs --scheduler tls://HOST:PORT" in capsys.readouterr().err


# 9 -------------------------------------------------------------------------------------

def test_plot_command_uses_the_header_units(toy_fmus, tmp_path, capsys, monkeypatch):
    path = _toy(tmp_path, toy_fmus, stop_time=0.2, step=1e-2)
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--no-plots",
                 "--quiet"]) == 0
    csv = tmp_path / "out" / "toy" / "results.csv"
    from matplotlib.figure import Figure
    labels = []
    original = Figure.savefig
    monkeypatch.setattr(Figure, "savefig", lambda fig, *a, **k: (
        labels.extend(ax.get_ylabel() for ax in fig.axes), original(fig, *a, **k)))
    assert main(["plot", str(csv), "plant.vx", "plant.chi"]) == 0
    assert (csv.parent / "results_plot.png").is_file()
    assert labels == ["plant.vx [m/s]", "plant.chi [rad]"]
    assert main(["plot", str(csv), "plant.vxx"]) == 2
    assert "did you mean 'plant.vx'" in capsys.readouterr().err


@real_fmus
def test_plot_of_an_event_stepped_run_draws_its_rows_as_points_and_the_means(tmp_path,
                                                                          monkeypatch):
    """Issue 23, item 5: an event-stepped run's rows alternate between two wing phases; the
    quick plot draws them as points, the wingbeat mean as a line, marks the last row (the
    stop time), and says how to record within each wingbeat. A fixed-step run: one line."""
    from matplotlib.figure import Figure
    drawn = []
    original = Figure.savefig
    monkeypatch.setattr(Figure, "savefig", lambda fig, *a, **k: (drawn.append(
        ([[(line.get_linestyle(), line.get_marker(), line.get_label()) for line in ax.lines]
          for ax in fig.axes], [t.get_text() for t in fig.texts])), original(fig, *a, **k)))
    for stepping in ("events", "fixed"):
        out = tmp_path / stepping
        assert main(["run", "speed_profile", "--stop-time", "1", "--stepping", stepping,
                     "--out", str(out), "--no-plots", "--quiet"]) == 0
        assert main(["plot", str(out / "speed_profile" / "results.csv"), "plant.chi"]) == 0
    (events, notes), (fixed, fixed_notes) = drawn
    styles = [(style, marker) for style, marker, _ in events[0]]
    assert styles == [("None", "."), ("None", "x"), ("-", "None")]
    assert "plant.chi_mean" in events[0][2][2] and "stop time" in events[0][1][2]
    assert any("--record-step" in n for n in notes)
    assert [(style, marker) for style, marker, _ in fixed[0]] == [("-", "None")]
    assert not fixed_notes


def test_run_figures_carry_the_stand_in_label_and_the_band_legend(toy_fmus, tmp_path,
                                                                  monkeypatch):
    from fwmav_cosim import results
    path = _toy(tmp_path, toy_fmus, stop_time=0.3, step=1e-2)
    result = run_scenario(load_scenario(path))
    result = dataclasses.replace(result, data_notes=["ToyFwmavPlant.fmu: STAND-IN data"])
    figures = []
    make = results._figure
    monkeypatch.setattr(results, "_figure", lambda **kw: figures.append(make(**kw)) or figures[-1])
    results.plot_tracking(result, tmp_path / "t.png")
    results.plot_controls(result, tmp_path / "c.png")
    for fig in figures:
        assert any("STAND-IN" in t.get_text() for t in fig.texts)
    legend = [t.get_text() for t in figures[0].axes[0].get_legend().get_texts()]
    assert any("within the wingbeat" in t for t in legend)     # fixed step: the band shows


def test_montecarlo_figure_labels_have_units():
    import pyarrow as pa

    from fwmav_cosim.campaign import column_label
    schema = pa.schema([pa.field("plant.mass", pa.float64(), metadata={"unit": "kg"})])
    mc = type("MC", (), {"schema": schema})()
    assert column_label(mc, "plant.mass") == "plant.mass [kg]"
    assert column_label(mc, "rms_vx_error") == "rms_vx_error [m/s]"
    assert column_label(mc, "max_abs_chi_error_deg") == "max_abs_chi_error_deg [deg]"


def test_gain_figures_give_each_gain_its_unit(small_design, tmp_path, monkeypatch):
    from fwmav_fmu import design
    saved = {}
    monkeypatch.setattr(design, "_save", lambda fig, path: saved.setdefault(Path(path).name, fig)
                        and Path(path))
    design.plot_design(small_design, tmp_path)
    legend = [t.get_text() for t in saved["gains_K.png"].axes[0].get_legend().get_texts()]
    assert legend == ["u [Hz/(m/s)]", "w [Hz/(m/s)]", "q [Hz/(rad/s)]", "chi [Hz/(rad)]"]
    legend = [t.get_text() for t in saved["gains_KI.png"].axes[1].get_legend().get_texts()]
    assert legend == ["int vx [rad/(m)]", "int vz [rad/(m)]", "int chi [rad/(rad s)]"]


# 10 ------------------------------------------------------------------------------------

def test_ssp_connectors_carry_units_and_libcosim_reads_the_parameter_set(toy_fmus, tmp_path):
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    from fwmav_cosim.ssp import SSC_NS, SSD_NS, SSV_NS
    path = _toy(tmp_path, toy_fmus, stop_time=0.2, step=1e-2)
    ssp = tmp_path / "toy.ssp"
    assert main(["export-ssp", str(path), str(ssp), "--set", "plant.u_start=0.07"]) == 0
    with zipfile.ZipFile(ssp) as zf:
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
    d, c, v = f"{{{SSD_NS}}}", f"{{{SSC_NS}}}", f"{{{SSV_NS}}}"
    plant = next(x for x in root.iter(d + "Component") if x.get("name") == "plant")
    units = {x.get("name"): x.find(c + "Real").get("unit")
             for x in plant.iter(d + "Connector") if x.find(c + "Real") is not None}
    assert units["u_mean"] == "m/s" and units["q_start"] == "rad/s" and units["chi_mean"] == "rad"
    defined = {u.get("name"): u.find(c + "BaseUnit").attrib
               for u in root.find(d + "Units").iter(c + "Unit")}
    assert defined["m/s"] == {"m": "1", "s": "-1"} and set(units.values()) - {None} <= set(defined)
    # every parameter, not only the scenario's: w_start at the FMU's default
    params = {p.get("name") for p in plant.iter(v + "Parameter")}
    assert {"u_start", "w_start", "q_start", "chi_start"} <= params
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(ssp), step_size=10_000_000)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    index = execution.slave_index_from_instance_name("plant")
    ref = next(x.reference for x in execution.slave_variables(index) if x.name == b"u_start")
    assert execution.step()
    assert observer.last_real_values(index, [ref]) == [0.07]


@real_fmus
def test_every_project_fmu_ships_its_requirements():
    for fmu in FMU_DIR.glob("*.fmu"):
        with zipfile.ZipFile(fmu) as zf:
            text = zf.read("resources/requirements.txt").decode()
        assert {line.split("==")[0] for line in text.splitlines()
                if line and not line.startswith("#")} == {"numpy", "scipy", "numba", "pythonfmu"}


# 11 ------------------------------------------------------------------------------------

def test_license_is_an_spdx_string():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT"
    build = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]
    assert any(r.startswith("setuptools>=77") for r in build["requires"])  # SPDX strings


def test_editable_install_takes_the_quiet_path():
    """setuptools' meta-path finder (flat layout) warns at every editable install; with
    package-dir "" = "." the packages' parent goes on sys.path as a plain .pth, silently."""
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert setuptools["package-dir"] == {"": "."}
    assert set(setuptools["packages"]["find"]["include"]) == {"fwmav_fmu*", "fwmav_cosim*"}


def test_list_aligns_every_description(capsys):
    from fwmav_cosim.scenario import list_scenarios
    assert cli.main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == list_scenarios()
    starts = {len(line) - len(line[len(line.split()[0]):].lstrip()) for line in lines}
    assert len(starts) == 1, starts          # every description in one column


def test_version_is_the_distributions(capsys):
    from importlib import metadata
    with pytest.raises(SystemExit) as done:
        cli.main(["--version"])
    assert done.value.code == 0
    printed = capsys.readouterr().out.strip()
    assert printed == f"fwmav-cosim {metadata.version('fwmav-cosim')}"


# 13 ------------------------------------------------------------------------------------

def test_cli_has_one_small_function_per_subcommand():
    tree = ast.parse(inspect.getsource(cli))
    lengths = {f.name: f.end_lineno - f.lineno + 1 for f in tree.body
               if isinstance(f, ast.FunctionDef)}
    assert lengths["build_parser"] <= 20
    commands = cli.build_parser()._subparsers._group_actions[0].choices
    for name in commands:
        adder = f"_add_{name.split('-')[0]}"
        assert adder in lengths, name
        assert lengths[adder] <= 70, (adder, lengths[adder])


# 14 ------------------------------------------------------------------------------------

def _scenario_elsewhere(tmp_path, toy_fmus):
    """A scenario whose FMU paths lead nowhere, and the FMUs in a folder of their own."""
    folder = builder.copy_as(toy_fmus, tmp_path / "built",
                             {k: builder.FMU_NAMES[k] for k in ("plant", "controller",
                                                                 "reference")})
    fake = {k: tmp_path / "nowhere" / builder.FMU_NAMES[k] for k in toy_fmus}
    return builder.write_scenario(tmp_path / "scen", fake, stop_time=0.1, step=1e-2), folder


def test_fmus_are_found_in_the_documented_places(toy_fmus, tmp_path, monkeypatch):
    from fwmav_cosim.errors import ScenarioError
    from fwmav_cosim.scenario import FMU_DIR_ENV, last_build_record
    path, folder = _scenario_elsewhere(tmp_path, toy_fmus)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv(FMU_DIR_ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioError, match="fwmav-cosim build") as info:
        load_scenario(path)
    assert "./fmus" in str(info.value) and FMU_DIR_ENV in str(info.value)
    monkeypatch.setenv(FMU_DIR_ENV, str(folder))                    # 5: the variable
    assert load_scenario(path).fmus["plant"].path.parent == folder.resolve()
    monkeypatch.delenv(FMU_DIR_ENV)
    record = last_build_record()                                      # 6: the last build
    record.parent.mkdir(parents=True)
    record.write_text(str(folder))
    assert load_scenario(path).fmus["plant"].path.parent == folder.resolve()
    local = builder.copy_as(toy_fmus, tmp_path / "fmus",              # 4: ./fmus first
                            {k: builder.FMU_NAMES[k] for k in ("plant", "controller",
                                                                "reference")})
    assert load_scenario(path).fmus["plant"].path.parent == local.resolve()


def test_build_subcommand_is_the_build_script():
    parser = cli.build_parser()
    args = parser.parse_args(["build", "fmus", "--dest", "x", "--quiet"])
    assert args.func is cli._cmd_build and args.dest == Path("x") and args.stage == "fmus"
    script = (ROOT / "build.py").read_text()
    assert "from fwmav_fmu.builder import" in script


def test_a_non_editable_install_carries_every_data_file():
    """What `pip install .` copies besides the .py files (package-data) covers every such
    file of the packages: the native layer's C sources too (``fwmav-cosim build`` compiles
    them). The install itself is checked by .ci/user_install."""
    import fnmatch
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]
    for package in ("fwmav_fmu", "fwmav_cosim"):
        for path in (ROOT / package).rglob("*"):
            if path.is_file() and path.suffix not in (".py", ".pyc") and \
                    "__pycache__" not in path.parts and path.name != "_stamp.txt":
                relative = path.relative_to(ROOT / package).as_posix()
                assert any(fnmatch.fnmatch(relative, g) for g in data[package]), relative


@real_fmus
def test_the_plant_says_it_runs_on_stand_in_data(tmp_path):
    scenario = with_overrides(load_scenario("speed_profile", fmu_dir=FMU_DIR), stop_time=0.2)
    result = run_scenario(scenario)
    assert result.data_notes and "STAND-IN data" in result.data_notes[0]
    assert result.data_notes[0].startswith("FwmavPlant.fmu: ")
    folder = write_results(result, tmp_path, plots=False)
    assert json.loads((folder / "summary.json").read_text())["data"] == result.data_notes


# 12 ------------------------------------------------------------------------------------

def test_quick_start_time_is_a_measured_one():
    """The quick start (docs/getting-started.md; the README points there) no longer claims
    "about a quarter of a second" (measured 0.9-1.4 s of printed wall time): it states the
    measured range, the command that measures it and the machine."""
    import re
    readme = (ROOT / "README.md").read_text()
    text = (ROOT / "docs" / "getting-started.md").read_text()
    assert "quarter of a second" not in readme + text
    m = re.search(r"`run` prints the flight's wall time \(FMU loading and\s+initialisation "
                  r"included\): ([\d.]+) to\s+([\d.]+) s, and the whole command takes "
                  r"([\d.]+) to ([\d.]+) s, figures drawn \(3 runs of\s+`/usr/bin/time python "
                  r"-m fwmav_cosim run speed_profile` on a shared 2-core x86_64 machine,\s+"
                  r"Debian 12", text)
    assert m and float(m[1]) < float(m[2]) < float(m[3]) < float(m[4]), m


def test_the_build_log_rounds_the_sampled_data_margins():
    """Issue 23, item 8: the sampled-data LQR's margins were printed as raw floats."""
    from fwmav_fmu.builder import margins_text
    text = margins_text({"spectral_radius": 0.912345678, "gain_margin": 5.420763056921543,
                         "gain_margin_lower": 0.31234567, "delay_margin_s": 0.0010956306807789013})
    assert text == "r = 0.91235, gain margin 5.421 (lower 0.312), delay margin 1.10 ms"
    assert "none" in margins_text({"spectral_radius": 1.2, "gain_margin": None,
                                   "gain_margin_lower": None, "delay_margin_s": None})
