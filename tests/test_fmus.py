"""The FMUs as an importer meets them: fmpy validate, the contract's names and units,
state round trips, bad inputs answered with fmi2Error, and the closed loop through FMI
against the same loop in-process."""
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE, free,  # noqa: E402
                        fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                        fmi2CallbackLoggerTYPE)
from fmpy.logging import addLoggerProxy  # noqa: E402
from ctypes import byref  # noqa: E402

from fwmav_fmu.slaves import interface  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
NAMES = ("FwmavPlant", "FwmavController", "TrimController", "FixedGainController", "SpeedReference")


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory, small_design):
    """FMUs built from this tree (a three-speed design) into a temporary folder.

    The build runs in a subprocess: pythonfmu's builder imports each slave script, and a
    slave module left in this process's sys.modules from a deleted build folder crashes
    the interpreter at exit once the FMUs are loaded (see the README's known limits).
    """
    import subprocess
    import sys
    from fwmav_fmu.design import write_schedule
    out = tmp_path_factory.mktemp("fmus")
    schedule = write_schedule(small_design, out / "design" / "gain_schedule.json")
    subprocess.run([sys.executable, "-c",
                    "import sys; from fwmav_fmu.slaves.packaging import build_all_fmus; "
                    "build_all_fmus(sys.argv[1], sys.argv[2], quiet=True)", str(schedule), str(out)],
                   check=True, cwd=ROOT, capture_output=True)
    return out


class Instance:
    def __init__(self, path, name, start=None):
        self.md = read_model_description(path)
        self.dir = extract(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.messages = []

        def logger(component, instance, status, category, message):
            self.messages.append(message.decode(errors="replace"))
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(self.callbacks))
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                               modelIdentifier=self.md.coSimulation.modelIdentifier,
                               instanceName=name)
        self.slave.instantiate(loggingOn=True, callbacks=self.callbacks)
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        for key, value in (start or {}).items():
            self.set(key, value)

    def init(self):
        self.slave.exitInitializationMode()
        return self

    def set(self, name, value):
        if self.types[name] == "String":
            self.slave.setString([self.vr[name]], [value])
        elif self.types[name] == "Integer":
            self.slave.setInteger([self.vr[name]], [int(value)])
        else:
            self.slave.setReal([self.vr[name]], [float(value)])

    def get(self, *names):
        return self.slave.getReal([self.vr[n] for n in names])

    def close(self, failed=False):
        """Terminate (unless it failed), free the instance, unload the binary, remove the folder."""
        if not failed:
            self.slave.terminate()
        self.slave.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_validate_reports_no_problem(fmu_dir, name):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmu_dir / f"{name}.fmu")) == []


@pytest.mark.parametrize("name,table", [("FwmavPlant", interface.PLANT),
                                        ("FwmavController", interface.CONTROLLER),
                                        ("TrimController", interface.CONTROLLER),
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


def _closed_loop(fmu_dir, stop, dt, controller="FwmavController", plant_start=None,
                 save_at=None, restore=False):
    plant = Instance(fmu_dir / "FwmavPlant.fmu", "plant", plant_start).init()
    ctl = Instance(fmu_dir / f"{controller}.fmu", "ctl").init()
    ref = Instance(fmu_dir / "SpeedReference.fmu", "ref", {"profile": "0:0, 0.1:0, 0.3:0.5"}).init()
    means = ["u_mean", "w_mean", "q_mean", "chi_mean", "vx_mean", "vz_mean", "psi"]
    rows, saved = [], None
    try:
        n = int(round(stop / dt))
        i = 0
        while i < n:
            t = i * dt
            if save_at is not None and i == save_at and saved is None:
                saved = (plant.slave.getFMUstate(), ctl.slave.getFMUstate(), ref.slave.getFMUstate())
            ctl.slave.setReal([ctl.vr["vx_ref"]], ref.get("vx_ref"))
            ctl.slave.setReal([ctl.vr[m] for m in means], plant.get(*means))
            ctl.slave.doStep(t, dt)
            plant.slave.setReal([plant.vr[k] for k in ("f", "phi0", "alpha0")],
                                ctl.get("f", "phi0", "alpha0"))
            plant.slave.doStep(t, dt)
            ref.slave.doStep(t, dt)
            rows.append(plant.get("vx", "vz", "chi", "vx_mean", "psi") + ctl.get("f", "phi0"))
            i += 1
            if restore and saved is not None and i == n:
                first = np.array(rows[save_at:])
                for inst, state in zip((plant, ctl, ref), saved):
                    inst.slave.setFMUstate(state)
                rows = rows[:save_at]
                i = save_at
                restore = False
                saved_first = first
        result = np.array(rows)
        return (result, saved_first) if save_at is not None else result
    finally:
        for inst in (plant, ctl, ref):
            inst.close()


def test_state_round_trip_reproduces_the_trajectory_bit_for_bit(fmu_dir):
    again, first = _closed_loop(fmu_dir, stop=0.3, dt=2e-3, save_at=60, restore=True)
    assert np.array_equal(again[60:], first)


def test_closed_loop_through_fmi_equals_in_process(fmu_dir, small_design, model):
    """The FMUs add no physics: the same loop run in-process gives the same numbers."""
    from fwmav_fmu.control_law import GainSchedule, ScheduledController
    from fwmav_fmu.design import schedule_dict
    from fwmav_fmu.plant import Plant
    from fwmav_fmu.reference import parse_profile
    dt, stop = 2e-3, 0.4
    through_fmi = _closed_loop(fmu_dir, stop, dt)
    schedule = GainSchedule(schedule_dict(small_design)["points"])
    hover = small_design.points[0].trim
    plant = Plant(model)
    plant.reset([*hover.state0, 0, 0, 0])
    plant.controls[:] = hover.controls
    ctl = ScheduledController(schedule)
    ctl.reset(0.0, 0.0, 0.0)
    profile = parse_profile("0:0, 0.1:0, 0.3:0.5")
    rows = []
    for i in range(int(round(stop / dt))):
        t = i * dt
        ctl.step(t, plant.state[6], plant.means, profile.at(t))
        plant.controls[:] = ctl.controls
        plant.advance(t + dt)
        rows.append([*plant.velocity(), plant.state[3], plant.means[4], plant.state[6],
                     *ctl.controls[:2]])
    np.testing.assert_allclose(through_fmi, np.array(rows), rtol=0, atol=1e-12)
    assert np.ptp(through_fmi[:, 5]) > 0            # the controller did act


@pytest.mark.parametrize("name,value,message", [
    ("f", float("nan"), "f = nan"),
    ("f", -3.0, "f = -3.0 Hz"),
    ("wind_x", float("inf"), "wind_x = inf"),
])
def test_plant_answers_bad_inputs_with_fmi2error(fmu_dir, name, value, message):
    plant = Instance(fmu_dir / "FwmavPlant.fmu", "plant").init()
    try:
        plant.slave.doStep(0.0, 1e-3)
        plant.set(name, value)
        with pytest.raises(FMICallException):
            plant.slave.doStep(1e-3, 1e-3)
        assert any(message in m for m in plant.messages), plant.messages
    finally:
        plant.close()


def test_bad_parameter_fails_initialisation(fmu_dir):
    plant = Instance(fmu_dir / "FwmavPlant.fmu", "plant", {"mass": -1.0})
    try:
        with pytest.raises(FMICallException):
            plant.slave.exitInitializationMode()
        assert any("'mass' = -1.0: must be > 0" in m for m in plant.messages), plant.messages
    finally:
        plant.close(failed=True)


def test_bad_profile_fails_initialisation(fmu_dir):
    ref = Instance(fmu_dir / "SpeedReference.fmu", "ref", {"profile": "0:0, 2:1, 1:0"})
    try:
        with pytest.raises(FMICallException):
            ref.slave.exitInitializationMode()
        assert any("time 1 not after 2" in m for m in ref.messages), ref.messages
    finally:
        ref.close(failed=True)


def test_reference_profile_values(fmu_dir):
    ref = Instance(fmu_dir / "SpeedReference.fmu", "ref", {"profile": "0:0, 2:0, 6:1"}).init()
    try:
        values = []
        for i in range(80):
            ref.slave.doStep(i * 0.1, 0.1)
            values.append(ref.get("vx_ref")[0])
        np.testing.assert_allclose(values[39], 0.5, atol=1e-12)   # t = 4 s, mid-ramp
        np.testing.assert_allclose(values[-1], 1.0)               # held after the last point
    finally:
        ref.close()
