"""The FMUs as an importer meets them: fmpy validate, the contract's names and units,
state round trips, bad inputs answered with fmi2Error, and the master's run of the FMUs
against ``fwmav_fmu.closed_loop`` in-process. FMU instances: tests/fmu_harness.py."""
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmu_harness import FmuCallError, errors, open_fmu

from fwmav_fmu.slaves import interface
from fwmav_cosim.exchange import Exchange
from fwmav_cosim.fmu import FmuInstance
from fwmav_cosim.master import _initialise, prepare, run_scenario
from fwmav_cosim.scenario import load_scenario
from fwmav_cosim.stepping import StepPolicy, gauss_seidel_order

ROOT = Path(__file__).resolve().parent.parent
NAMES = ("FwmavPlant", "FwmavController", "TrimController", "FixedGainController", "SpeedReference",
         "FwmavSampledLQR")


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory, small_design):
    """FMUs built from this tree (a three-speed design) into a temporary folder.

    The build runs in a subprocess: pythonfmu's builder imports each slave script, and a
    slave module left in this process's sys.modules from a deleted build folder crashes
    the interpreter at exit once the FMUs are loaded (see docs/limits.md).
    """
    import subprocess
    import sys
    from fwmav_fmu.design import write_schedule
    out = tmp_path_factory.mktemp("fmus")
    schedule = write_schedule(small_design, out / "design" / "gain_schedule.json")
    from fwmav_fmu.sampled_lqr import SCHEDULE_FILE, design_sampled_schedule, write_sampled_schedule
    write_sampled_schedule(design_sampled_schedule(small_design, analysis=False),
                           out / "design" / SCHEDULE_FILE)     # FwmavSampledLQR is built too
    subprocess.run([sys.executable, "-c",
                    "import sys; from fwmav_fmu.slaves.packaging import build_all_fmus; "
                    "build_all_fmus(sys.argv[1], sys.argv[2], quiet=True)", str(schedule), str(out)],
                   check=True, cwd=ROOT, capture_output=True)
    return out


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_validate_reports_no_problem(fmu_dir, name):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmu_dir / f"{name}.fmu")) == []


@pytest.mark.parametrize("name,table", [("FwmavPlant", interface.PLANT),
                                        ("FwmavController", interface.CONTROLLER),
                                        ("TrimController", interface.CONTROLLER),
                                        ("FwmavSampledLQR", interface.CONTROLLER),
                                        ("SpeedReference", interface.REFERENCE)])
def test_model_description_honours_the_contract(fmu_dir, name, table):
    md = read_model_description(fmu_dir / f"{name}.fmu")
    variables = {v.name: v for v in md.modelVariables}
    for var, causality, unit, _ in table:
        assert variables[var].causality == causality, var
        assert variables[var].type == "Real"
        assert variables[var].unit == unit
        assert variables[var].description
    outputs = [u.variable.name for u in md.outputs]
    assert sorted(outputs) == sorted(v for v, c, *_ in table if c == "output")
    for unknown in md.outputs:
        assert unknown.dependencies == []            # no direct feedthrough
    assert md.defaultExperiment is not None
    assert md.coSimulation.canGetAndSetFMUstate or name == "SpeedReference"


PROFILE = "0:0, 0.1:0, 0.3:0.5"


def _scenario(fmu_dir, tmp_path, stop, step):
    """The closed loop of the FMUs in ``fmu_dir``: fixed step, Gauss-Seidel, :data:`PROFILE`."""
    path = tmp_path / "fmus_closed_loop.toml"
    path.write_text(f"""name = "fmus_closed_loop"
stop_time = {stop!r}
step = {step!r}
algorithm = "gauss-seidel"
stepping = "fixed"
[fmus.plant]
path = '{(fmu_dir / "FwmavPlant.fmu").as_posix()}'
[fmus.controller]
path = '{(fmu_dir / "FwmavController.fmu").as_posix()}'
[fmus.reference]
path = '{(fmu_dir / "SpeedReference.fmu").as_posix()}'
[fmus.reference.start]
profile = "{PROFILE}"
""")
    return load_scenario(path, fmu_kind="python")


def test_state_round_trip_reproduces_the_trajectory_bit_for_bit(fmu_dir, tmp_path):
    """Save every FMU's state at step 60, run on to step 150, restore, run again: the
    master's own parts (instances, exchange, step policy), stepped by hand only to save
    and restore in the middle."""
    scenario = _scenario(fmu_dir, tmp_path, stop=0.3, step=2e-3)
    mds, recorded, _ = prepare(scenario)
    instances = {role: FmuInstance(spec, mds[role]) for role, spec in scenario.fmus.items()}
    order = [instances[r] for r in gauss_seidel_order(instances)]
    policy = StepPolicy(scenario)
    exchange = Exchange(instances, scenario.connections, recorded)
    saved_at, n = 60, 150

    def run(first, last):
        rows, t = [], scenario.start_time + first * scenario.step
        for k in range(first, last):
            t_next = policy.next_time(t, k, exchange)
            policy.advance(order, exchange, t, t_next - t)
            rows.append(exchange.row())
            t = t_next
        return np.array(rows)
    try:
        _initialise(scenario, order, exchange)
        run(0, saved_at)
        states = {inst.role: inst.call("getFMUstate") for inst in order}
        first = run(saved_at, n)
        for inst in order:
            inst.call("setFMUstate", states[inst.role])
        again = run(saved_at, n)
        for inst in order:
            inst.call("freeFMUstate", states[inst.role])
    finally:
        for inst in order:
            inst.close()
    assert first.shape == (n - saved_at, len(recorded))
    assert np.ptp(first[:, recorded.index("controller.f")]) > 0       # the loop did act
    assert np.array_equal(again, first)


def test_closed_loop_through_fmi_equals_in_process(fmu_dir, tmp_path, small_design, model):
    """The FMUs add no physics: the master's run of the FMUs and
    ``fwmav_fmu.closed_loop.run_closed_loop`` give the same numbers."""
    from fwmav_fmu.closed_loop import run_closed_loop
    from fwmav_fmu.control_law import GainSchedule
    from fwmav_fmu.design import schedule_dict
    from fwmav_fmu.reference import parse_profile
    dt, stop = 2e-3, 0.4
    through_fmi = run_scenario(_scenario(fmu_dir, tmp_path, stop, dt))
    assert through_fmi.status == "completed", through_fmi.message
    hover = small_design.points[0].trim
    in_process = run_closed_loop(model, GainSchedule(schedule_dict(small_design)["points"]),
                                 parse_profile(PROFILE), stop, [*hover.state0, 0, 0, 0],
                                 step=dt, stepping="fixed")
    np.testing.assert_allclose(through_fmi.time[1:], in_process["time"], rtol=0, atol=1e-15)
    columns = {"vx": "plant.vx", "vz": "plant.vz", "chi": "plant.chi",
               "vx_mean": "plant.vx_mean", "vz_mean": "plant.vz_mean",
               "chi_mean": "plant.chi_mean", "psi": "plant.psi", "f": "controller.f",
               "phi0": "controller.phi0", "alpha0": "controller.alpha0"}
    for name, column in columns.items():
        np.testing.assert_allclose(through_fmi.column(column)[1:], in_process[name], rtol=0,
                                   atol=1e-12, err_msg=name)
    assert np.ptp(in_process["f"]) > 0            # the controller did act


@pytest.mark.parametrize("name,value,message", [
    ("f", float("nan"), "f = nan: must be a finite number"),
    ("f", -3.0, "f = -3.0 Hz"),
    ("wind_x", float("inf"), "wind_x = inf: must be a finite number"),
])
def test_plant_answers_bad_inputs_with_fmi2error(fmu_dir, name, value, message):
    """f <= 0 fails the next step; NaN and inf are refused at fmi2SetReal (issue 26)."""
    plant = open_fmu(fmu_dir / "FwmavPlant.fmu", "plant")
    try:
        plant.call("exitInitializationMode")
        plant.do_step(0.0, 1e-3)
        with pytest.raises(FmuCallError, match="fmi2SetReal" if value != value or
                           abs(value) == float("inf") else "fmi2DoStep"):
            plant.set(name, value)
            plant.do_step(1e-3, 1e-3)
        assert any(message in m for m in errors(plant)), list(plant.log)
    finally:
        plant.close()


def test_bad_parameter_is_refused_naming_it_not_a_file(fmu_dir):
    """Below its modelDescription min, mass is refused at fmi2SetReal (issue 18); the
    physics' own check behind it names the parameter, not the FMU's extracted vehicle file."""
    plant = open_fmu(fmu_dir / "FwmavPlant.fmu", "plant")
    try:
        with pytest.raises(FmuCallError):
            plant.set("mass", -1.0)
        assert any("mass = -1 is outside its range" in m for m in errors(plant)), \
            list(plant.log)
    finally:
        plant.close()
    from fwmav_fmu.errors import DataFileError
    from fwmav_fmu.params import load_model
    with pytest.raises(DataFileError, match=r"^parameters: field 'mass' = -1\.0: must be > 0$"):
        load_model().with_(mass=-1.0)


def test_bad_profile_fails_initialisation(fmu_dir):
    ref = open_fmu(fmu_dir / "SpeedReference.fmu", "ref", {"profile": "0:0, 2:1, 1:0"})
    try:
        with pytest.raises(FmuCallError):
            ref.call("exitInitializationMode")
        assert any("time 1 not after 2" in m for m in errors(ref)), list(ref.log)
    finally:
        ref.close()


def test_reference_profile_values(fmu_dir):
    ref = open_fmu(fmu_dir / "SpeedReference.fmu", "ref", {"profile": "0:0, 2:0, 6:1"})
    try:
        ref.call("exitInitializationMode")
        values = []
        for i in range(80):
            ref.do_step(i * 0.1, 0.1)
            values.append(ref.get("vx_ref"))
        np.testing.assert_allclose(values[39], 0.5, atol=1e-12)   # t = 4 s, mid-ramp
        np.testing.assert_allclose(values[-1], 1.0)               # held after the last point
    finally:
        ref.close()
