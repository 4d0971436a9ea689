"""The portable FMUs (``fmus/portable/``, ``fmus/portable/fmi3/``: the shipped models in C, no
Python on the target; fwmav_fmu/slaves/native/portable.py) against the Python FMUs they are
made from, model by model and for both FMI versions:

- the modelDescription is the Python FMU's, parsed and compared element by element, except
  what portable.py changes on purpose (GUID / instantiation token, generation tool and date,
  ``needsExecutionTool``, the FMI 2.0 ``SourceFiles``), and fmpy's validation finds nothing;
- every reference result of the cross-check layout (``python -m fwmav_cosim cross-check``,
  written here from the Python FMUs of fmus/ so that it is of this build) is reproduced by
  fmpy flying the portable FMU, to 1e-10 of each column's largest magnitude;
- the export layer's guarantees (tests/test_native_layer.py, test_export_layer.py and
  test_fmi3.py run on both kinds where they apply; here what they do not cover): the state
  machine's refusals, call by call and state by state, answered as the Python FMU answers
  them; NULL arrays, unknown value references, wrong types, out-of-range and NaN values
  (refused at the set),
  communication points off the instance's time; a bad parameter at initialisation, a bad
  input in a step or at an event, the physics' warnings (the messages equal to the Python
  FMU's, but for the schedule's file name); FMI 3.0 early return and event flags; eight threads flying their own
  closed loops at once; instantiate / free cycles that unload and reload the binary;
  FMU-state round trips (also across fmi2Reset); reset and re-run;
- the orchestrator flies the same numbers with ``fmu_kind="portable"`` as with ``"python"``.

The FMUs are taken from ``$FWMAV_TEST_FMU_DIR`` (default: fmus/; the portable ones from its
``portable/``), as in tests/test_native_layer.py; skipped if they are not built
(``python build.py fmus``).
"""
import ctypes
import math
import os
import re
import threading
import zipfile
from ctypes import byref, c_bool, c_char_p, c_double, c_int32, c_uint32, c_void_p
from itertools import count
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from fwmav_cosim import cross_check
from fwmav_cosim.fmu import FmuInstance, read_description
from fwmav_cosim.scenario import FmuSpec

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = Path(os.environ.get("FWMAV_TEST_FMU_DIR", ROOT / "fmus")).resolve()
PORTABLE_DIR = FMU_DIR / "portable"
MODELS = ("FwmavPlant", "FwmavController", "TrimController", "FixedGainController",
          "FwmavSampledLQR", "SpeedReference", "GustWind")
CONTROLLERS = ("FwmavController", "TrimController", "FixedGainController", "FwmavSampledLQR")
VERSIONS = (2, 3)
KINDS = ("python", "portable")
OK, WARNING, ERROR = 0, 1, 3


def fmu_path(kind, version, model):
    """fmus/[portable/][fmi3/]<model>.fmu"""
    base = PORTABLE_DIR if kind == "portable" else FMU_DIR
    return (base / "fmi3" if version == 3 else base) / f"{model}.fmu"


_missing = [str(fmu_path(k, v, m)) for k in KINDS for v in VERSIONS for m in MODELS
            if not fmu_path(k, v, m).is_file()]
pytestmark = pytest.mark.skipif(bool(_missing), reason=f"FMUs not built ({len(_missing)} "
                                f"missing, e.g. {_missing[:1]}): run python build.py fmus")

CASES = [(v, m) for v in VERSIONS for m in MODELS]
CASE_IDS = [f"fmi{v}-{m}" for v, m in CASES]


# ---- the model descriptions -------------------------------------------------------------------

CHANGED_ROOT_ATTRIBUTES = ("guid", "instantiationToken", "generationTool", "generationDateAndTime")


def _md_root(path):
    with zipfile.ZipFile(path) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def _without_changes(root):
    """The parsed modelDescription without what portable.py changes on purpose."""
    for key in CHANGED_ROOT_ATTRIBUTES:
        root.attrib.pop(key, None)
    cosim = root.find("CoSimulation")
    cosim.attrib.pop("needsExecutionTool", None)
    for files in cosim.findall("SourceFiles"):
        cosim.remove(files)
    for annotations in root.findall("VendorAnnotations") + root.findall("Annotations"):
        root.remove(annotations)                      # the PortableOf annotation (portable.py)
    return root


def _tree(element):
    """An element as comparable data: tag, attributes, text, children in order."""
    return (element.tag, dict(element.attrib), (element.text or "").strip(),
            [_tree(child) for child in element])


def _variables(root):
    """name -> every attribute of the variable and of its type element (FMI 2.0) or the
    variable element itself (FMI 3.0), with the type's tag and the children (Start,
    Dimension, ...)."""
    out = {}
    for element in root.find("ModelVariables"):
        fields = dict(element.attrib)
        if element.tag == "ScalarVariable":
            type_element = element[0]
            fields.update(type=type_element.tag, **{f"type.{k}": v for k, v in
                                                    type_element.attrib.items()})
            children = [_tree(c) for c in type_element]
        else:
            fields["type"] = element.tag
            children = [_tree(c) for c in element]
        fields["children"] = children
        out[element.get("name")] = fields
    return out


@pytest.mark.parametrize("version,model", CASES, ids=CASE_IDS)
def test_model_description_is_the_python_fmus_but_for_what_portable_changes(version, model):
    python, portable = _md_root(fmu_path("python", version, model)), \
        _md_root(fmu_path("portable", version, model))
    token = "instantiationToken" if version == 3 else "guid"
    # what differs, and how
    assert python.get(token) and portable.get(token) and python.get(token) != portable.get(token)
    assert portable.get("generationTool") == "fwmav-cosim portable C model"
    assert python.find("CoSimulation").get("needsExecutionTool") == "true"
    assert portable.find("CoSimulation").get("needsExecutionTool") == "false"
    source_lists = portable.find("CoSimulation").findall("SourceFiles")
    assert len(source_lists) == (0 if version == 3 else 1)   # FMI 3.0: buildDescription.xml
    assert python.find("CoSimulation").findall("SourceFiles") == []
    # which Python FMU it was made from (the orchestrator flies it only beside that one)
    [made_of] = list(portable.iter("PortableOf"))
    assert made_of.get("of") == python.get(token)
    assert not list(python.iter("PortableOf"))
    # the rest, piece by piece for a readable failure, then as a whole
    python, portable = _without_changes(python), _without_changes(portable)
    assert portable.attrib == python.attrib
    assert portable.find("CoSimulation").attrib == python.find("CoSimulation").attrib  # flags
    v_python, v_portable = _variables(python), _variables(portable)
    assert list(v_portable) == list(v_python)                       # names, in order
    for name, fields in v_python.items():
        assert v_portable[name] == fields, name                     # vr, causality, ... start
    for section in ("UnitDefinitions", "TypeDefinitions", "LogCategories", "DefaultExperiment",
                    "ModelStructure"):
        a, b = python.find(section), portable.find(section)
        assert (a is None) == (b is None), section
        if a is not None:
            assert _tree(b) == _tree(a), section
    assert _tree(portable) == _tree(python)


@pytest.mark.parametrize("version,model", CASES, ids=CASE_IDS)
def test_the_source_files_listed_are_shipped_with_the_binaries(version, model):
    """FMI 2.0: the SourceFiles of the modelDescription; FMI 3.0: sources/buildDescription.xml.
    Each named file is in sources/, with the headers they include; linux64 and win64 binaries."""
    path = fmu_path("portable", version, model)
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        if version == 3:
            build = ET.fromstring(z.read("sources/buildDescription.xml"))
            listed = [e.get("name") for e in build.iter("SourceFile")]
            assert build.find("BuildConfiguration").get("modelIdentifier") == model
        else:
            listed = [e.get("name") for e in _md_root(path).iter("File")]
    assert listed and "fwmav_data.c" in listed and len(set(listed)) == len(listed)
    shipped_c = {n[len("sources/"):] for n in names
                 if n.startswith("sources/") and n.endswith(".c")}
    assert set(listed) == shipped_c
    for header in ("fwmav_export.h", "cmodel.h", "glue.h", "plant_core.h", "laws.h"):
        assert f"sources/{header}" in names
    folders = ("x86_64-linux", "x86_64-windows") if version == 3 else ("linux64", "win64")
    assert f"binaries/{folders[0]}/{model}.so" in names
    assert f"binaries/{folders[1]}/{model}.dll" in names


@pytest.mark.parametrize("version,model", CASES, ids=CASE_IDS)
def test_fmpy_validates_the_portable_fmu_clean(version, model):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmu_path("portable", version, model))) == []


# ---- the cross-check reference results ----------------------------------------------------------

XC_CASES = [(v, c.model) for v in VERSIONS for c in cross_check.MODEL_CASES]
XC_RTOL = 1e-10


@pytest.fixture(scope="module")
def layout(tmp_path_factory):
    """The cross-check layout of every model, from the Python FMUs of fmus/ (what
    ``python -m fwmav_cosim cross-check`` writes into fmus/cross-check/)."""
    from fwmav_cosim.cli import main
    dest = tmp_path_factory.mktemp("cross-check")
    assert main(["cross-check", "--dest", str(dest), "--fmu-dir", str(FMU_DIR)]) == 0
    return dest


@pytest.mark.parametrize("version,model", XC_CASES, ids=[f"fmi{v}-{m}" for v, m in XC_CASES])
def test_fmpy_flying_the_portable_fmu_reproduces_the_reference(layout, tmp_path, version, model):
    """fmpy's simulate_fmu with the layout's settings (its ReadMe's command), the portable FMU
    in place of the folder's (Python) FMU: every column within 1e-10 of its largest
    magnitude (cross_check.compare_result with rtol 1e-10, atol 0), on the same times.
    Measured: the plant and the reference exactly; the controllers within 2e-16."""
    import fmpy
    from fmpy.util import read_csv, read_ref_opt_file, write_csv
    folder = cross_check.model_folder(layout, version, model)
    reference_fmu = _md_root(folder / f"{model}.fmu")
    assert reference_fmu.find("CoSimulation").get("needsExecutionTool") == "true"  # Python's
    opt = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    inputs = folder / f"{model}_in.csv"
    result = fmpy.simulate_fmu(str(fmu_path("portable", version, model)),
                               start_time=opt["StartTime"], stop_time=opt["StopTime"],
                               output_interval=opt["StepSize"],
                               input=read_csv(str(inputs)) if inputs.is_file() else None)
    out = tmp_path / "result.csv"
    write_csv(str(out), result)
    comparison = cross_check.compare_result(out, folder, rtol=XC_RTOL, atol=0.0)
    worst = max(comparison.columns, key=lambda c: c.rel)
    print(f"{model} FMI {version}.0: largest error {worst.rel:.3g} of its column's largest "
          f"magnitude, in {worst.name}")                      # pytest -rP shows it
    assert not comparison.interpolated and comparison.coverage_problem is None
    assert comparison.ok, "\n".join(cross_check.comparison_report(comparison, out, folder))
    outputs = [v.name for v in read_description(folder / f"{model}.fmu").modelVariables
               if v.causality == "output"]
    assert [c.name for c in comparison.columns] == outputs           # every output compared


# ---- one instance, raw C calls -------------------------------------------------------------------

_SERIAL = count(1)


def vrs(*values):
    return (c_uint32 * len(values))(*values)


def reals(*values):
    return (c_double * len(values))(*values)


class Session:
    """One instance through the master's own FmuInstance (fmpy's binding, its log), opened
    (instantiated, FMI 2.0 set up, ``start`` values set); every call is a raw C call that
    returns the FMI status, with the error messages logged during it (``last``)."""

    def __init__(self, kind, version, model, start=None, events=False):
        self.kind, self.version, self.model = kind, version, model
        path = fmu_path(kind, version, model)
        self.md = read_description(path)
        self.name = f"{model}_{next(_SERIAL)}"
        self.inst = FmuInstance(FmuSpec(self.name, path, dict(start or {})), self.md,
                                events=events)
        self.inst.open(0.0, None)
        self.dll, self.c = self.inst.slave.dll, self.inst.slave.component
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.vr = {n: v.valueReference for n, v in self.vars.items()}
        self.last, self.warned = [], []
        self.start = dict(start or {})

    def fn(self, name):
        """The C function fmi2<name> / fmi3<name>."""
        return getattr(self.dll, f"fmi{self.version}{name}")

    def call(self, name, *args):
        self.inst.log.clear()
        status = self.fn(name)(self.c, *args)
        self.last = self.errors()
        self.warned += self.errors(WARNING)
        return status

    def errors(self, status=ERROR):
        """Error (or warning) messages of the log (the master's label and this instance's
        name taken out, so that two sessions' messages compare)."""
        return [re.sub(r"^\[[A-Z]+\] ", "", text).replace(self.name, "<instance>")
                for level, text in self.inst.log
                if (level >= ERROR if status == ERROR else level == status)]

    # the legal sequence
    def enter_init(self, start_time=0.0):
        if self.version == 3:
            return self.call("EnterInitializationMode", False, 0.0, start_time, False, 0.0)
        return self.call("EnterInitializationMode")

    def exit_init(self):
        return self.call("ExitInitializationMode")

    def init(self):
        assert self.enter_init() == OK, self.last
        assert self.exit_init() == OK, self.last
        if self.inst.events:
            assert self.call("EnterStepMode") == OK, self.last

    def step(self, t, h):
        if self.version == 3:
            self.flags = [c_bool(), c_bool(), c_bool(), c_double()]
            return self.call("DoStep", t, h, True, *[byref(f) for f in self.flags])
        return self.call("DoStep", t, h, True)

    def get_reals(self, names):
        n = len(names)
        values = reals(*[0.0] * n)
        refs = vrs(*[self.vr[x] for x in names])
        status = self.call("GetFloat64", refs, n, values, n) if self.version == 3 else \
            self.call("GetReal", refs, n, values)
        assert status == OK, self.last
        return list(values)

    def set_reals(self, mapping):
        n = len(mapping)
        refs, values = vrs(*[self.vr[x] for x in mapping]), reals(*mapping.values())
        return self.call("SetFloat64", refs, n, values, n) if self.version == 3 else \
            self.call("SetReal", refs, n, values)

    def set_int(self, name, value):
        refs, values = vrs(self.vr[name]), (c_int32 * 1)(value)
        return self.call("SetInt32", refs, 1, values, 1) if self.version == 3 else \
            self.call("SetInteger", refs, 1, values)

    def get_ints(self, names):
        n = len(names)
        values, refs = (c_int32 * max(n, 1))(), vrs(*[self.vr[x] for x in names])
        status = self.call("GetInt32", refs, n, values, n) if self.version == 3 else \
            self.call("GetInteger", refs, n, values)
        assert status == OK, self.last
        return list(values)[:n]

    def get_strings(self, names):
        n = len(names)
        values, refs = (c_char_p * max(n, 1))(), vrs(*[self.vr[x] for x in names])
        status = self.call("GetString", refs, n, values, n) if self.version == 3 else \
            self.call("GetString", refs, n, values)
        assert status == OK, self.last
        return [v.decode() for v in list(values)[:n]]

    def get_state(self, into=None):
        state = into if into is not None else c_void_p()
        name = "GetFMUState" if self.version == 3 else "GetFMUstate"
        assert self.call(name, byref(state)) == OK, self.last
        return state

    def set_state(self, state):
        return self.call("SetFMUState" if self.version == 3 else "SetFMUstate", state)

    def free_state(self, state):
        return self.call("FreeFMUState" if self.version == 3 else "FreeFMUstate", byref(state))

    def apply_start(self):
        """Set the session's start values again (what a host does after fmi2Reset)."""
        for name, value in self.start.items():
            self.inst.set(name, value)

    def names(self, types=("Real",), causalities=("output",)):
        return [v.name for v in self.md.modelVariables
                if v.type in types and v.causality in causalities]

    def close(self):
        self.inst.close()


# ---- flights of one model, with inputs that make it act ------------------------------------------

STEP = 2e-3
FLIGHT_START = {
    "SpeedReference": {"profile": "0:0, 0.05:1, 0.1:0.5, 1:0.5"},
    "GustWind": {"shape": "one_minus_cosine", "amplitude_x": 0.3, "amplitude_z": -0.1,
                 "start_time": 0.02, "duration": 0.06},
}


def flight_inputs(session, k, t):
    """The inputs of step k from t: the plant's f stepped up by 1 Hz after 50 steps; the
    controllers see psi turning at 24 Hz (a crossing every ~21 ms) and a speed demand."""
    if session.model == "FwmavPlant":
        return {"f": float(session.vars["f"].start) + (1.0 if k >= 50 else 0.0)}
    if session.model in CONTROLLERS:
        return {"psi": 2 * math.pi * 24.0 * t, "vx_ref": 0.4 if t > 0.03 else 0.0,
                "vx_mean": 0.2 * t, "u_mean": 0.2 * t, "q_mean": 0.1 * math.sin(40 * t)}
    return {}


def fly(session, first, n, h=STEP):
    """Steps first .. first + n - 1 (t_k = k h), inputs set before each; every Real output
    after each step, as rows."""
    outputs = session.names()
    rows = []
    for k in range(first, first + n):
        inputs = flight_inputs(session, k, k * h)
        if inputs:
            assert session.set_reals(inputs) == OK, session.last
        assert session.step(k * h, h) <= WARNING, session.last
        rows.append(session.get_reals(outputs))
    return np.array(rows)


# ---- the state machine ---------------------------------------------------------------------------

STATES = {2: ("instantiated", "initialization mode", "step complete", "terminated", "error"),
          3: ("instantiated", "initialization mode", "event mode", "step mode", "terminated",
              "error")}
ALWAYS = {"Reset", "SetDebugLogging", "GetFMUstate", "SetFMUstate", "FreeFMUstate"}
"""Allowed in every state (the FMU-state calls keep FMI 2.0's names here for both versions)."""
# FMI 2.0 section 4.2.4 (Co-Simulation): where each call is allowed; fmi2CancelStep only while
# an asynchronous step is in progress, which these FMUs never have. (The getters, reset and
# the FMU-state calls also in the error state, for diagnostics.)
ALLOWED2 = {
    "instantiated": {"SetupExperiment", "EnterInitializationMode", "SetReal"} | ALWAYS,
    "initialization mode": {"ExitInitializationMode", "GetReal", "GetInteger", "SetReal"} | ALWAYS,
    "step complete": {"DoStep", "Terminate", "GetReal", "GetInteger", "SetReal"} | ALWAYS,
    "terminated": {"GetReal", "GetInteger"} | ALWAYS,
    "error": {"GetReal", "GetInteger"} | ALWAYS,
}
# FMI 3.0 section 4.2 (Co-Simulation, eventModeUsed): as FMI 2.0 with Event Mode and Step Mode;
# the getters also in Instantiated (the API file allows them there; start values).
ALLOWED3 = {
    "instantiated": {"EnterInitializationMode", "GetFloat64", "GetInt32", "SetFloat64"} | ALWAYS,
    "initialization mode": {"ExitInitializationMode", "GetFloat64", "GetInt32", "SetFloat64"}
    | ALWAYS,
    "event mode": {"EnterStepMode", "UpdateDiscreteStates", "Terminate", "GetFloat64", "GetInt32",
                   "SetFloat64"} | ALWAYS,
    "step mode": {"EnterEventMode", "DoStep", "Terminate", "GetFloat64", "GetInt32",
                  "SetFloat64"} | ALWAYS,
    "terminated": {"GetFloat64", "GetInt32"} | ALWAYS,
    "error": {"GetFloat64", "GetInt32"} | ALWAYS,
}


def _state_calls(s):
    """Each call of the state machine with valid arguments: name -> () -> status."""
    psi, f, spb = vrs(s.vr["psi"]), vrs(s.vr["f"]), vrs(s.vr["steps_per_beat"])
    value, integer = reals(0.0), (c_int32 * 1)()
    now = getattr(s, "now", 0.0)

    def state_call(which):
        def run():
            state = c_void_p()
            get = "GetFMUState" if s.version == 3 else "GetFMUstate"
            status = s.call(get, byref(state))
            if which == "get" or status != OK:
                return status
            if which == "set":
                return s.call(get.replace("Get", "Set"), state)
            return s.call(get.replace("Get", "Free"), byref(state))
        return run

    calls = {"Reset": lambda: s.call("Reset"),
             "SetDebugLogging": lambda: s.call("SetDebugLogging", True, 0, None),
             "GetFMUstate": state_call("get"), "SetFMUstate": state_call("set"),
             "FreeFMUstate": state_call("free"),
             "EnterInitializationMode": s.enter_init, "ExitInitializationMode": s.exit_init,
             "DoStep": lambda: s.step(now, 1e-3), "Terminate": lambda: s.call("Terminate")}
    if s.version == 2:
        calls.update({
            "SetupExperiment": lambda: s.call("SetupExperiment", False, 0.0, 0.0, False, 0.0),
            "CancelStep": lambda: s.call("CancelStep"),
            "GetReal": lambda: s.call("GetReal", psi, 1, value),
            "GetInteger": lambda: s.call("GetInteger", spb, 1, integer),
            "SetReal": lambda: s.call("SetReal", f, 1, reals(24.0))})
    else:
        flags = [c_bool() for _ in range(5)] + [c_double()]
        calls.update({
            "EnterEventMode": lambda: s.call("EnterEventMode"),
            "EnterStepMode": lambda: s.call("EnterStepMode"),
            "UpdateDiscreteStates": lambda: s.call("UpdateDiscreteStates",
                                                   *[byref(x) for x in flags]),
            "GetFloat64": lambda: s.call("GetFloat64", psi, 1, value, 1),
            "GetInt32": lambda: s.call("GetInt32", spb, 1, integer, 1),
            "SetFloat64": lambda: s.call("SetFloat64", f, 1, reals(24.0), 1)})
    return calls


def _session_in(kind, version, state):
    """A plant instance in ``state`` (FMI 3.0: with Event Mode)."""
    bad = {"steps_per_beat": 3} if state == "error" else None   # its initialisation fails
    s = Session(kind, version, "FwmavPlant", start=bad, events=version == 3)
    s.now = 0.0
    if state == "instantiated":
        return s
    s.enter_init()
    if state == "initialization mode":
        return s
    status = s.exit_init()
    assert status == (ERROR if state == "error" else OK), s.last
    if state in ("error", "event mode"):
        return s
    if version == 3:
        assert s.call("EnterStepMode") == OK, s.last
    assert s.step(0.0, 1e-3) == OK, s.last
    s.now = 1e-3
    if state == "terminated":
        assert s.call("Terminate") == OK, s.last
    return s


@pytest.mark.parametrize("version", VERSIONS)
def test_every_call_the_state_machine_forbids_is_refused_as_the_python_fmu_refuses_it(version):
    """For each state and each call the FMI standard's table forbids there: fmiXError and one
    log line naming the function and the state the instance is still in (the refusals are
    made one after the other on one instance), word for word the Python FMU's. Each allowed
    call, on a fresh instance in that state, succeeds without an error."""
    allowed = ALLOWED2 if version == 2 else ALLOWED3
    fmi = f"fmi{version}"
    for state in STATES[version]:
        answers = {}
        for kind in KINDS:
            s = _session_in(kind, version, state)
            calls = _state_calls(s)
            assert set(calls) >= set(allowed[state])
            answers[kind] = [(name, calls[name](), s.last) for name in sorted(calls)
                             if name not in allowed[state]]
            s.close()
        assert answers["portable"] == answers["python"], state
        for name, status, logged in answers["portable"]:
            assert status == ERROR, (state, name)
            assert len(logged) == 1 and logged[0].startswith(f"{fmi}{name}: "), (state, logged)
            if not (version == 3 and name == "EnterStepMode" and state == "initialization mode"):
                assert f"not allowed in state '{state}'" in logged[0], logged
        for name in sorted(allowed[state]):
            s = _session_in("portable", version, state)
            status = _state_calls(s)[name]()
            assert status == OK and s.last == [], (state, name, status, s.last)
            s.close()


# ---- arguments -----------------------------------------------------------------------------------

def _odd_init_calls(s):
    """As :func:`_odd_calls`, for initialization mode: what only a fixed parameter (the
    Integer and String variables) could show, and the ranges of the Integer."""
    v3 = s.version == 3
    n_args = (1,) if v3 else ()
    set_int = "SetInt32" if v3 else "SetInteger"
    out = []
    for v in s.md.modelVariables:
        ref = vrs(v.valueReference)
        if v.type == "String":
            out += [("set string: a NULL string", lambda ref=ref: s.call(
                        "SetString", ref, 1, (c_char_p * 1)(None), *n_args), True),
                    ("set string: NULL values", lambda ref=ref: s.call(
                        "SetString", ref, 1, None, *n_args), True),
                    ("set string: an empty one", lambda ref=ref: s.call(
                        "SetString", ref, 1, (c_char_p * 1)(b""), *n_args), False),
                    ("set string: back to the start value", lambda ref=ref, v=v: s.call(
                        "SetString", ref, 1, (c_char_p * 1)(str(s.start.get(v.name, v.start))
                                                            .encode()), *n_args), False)]
        if v.type == "Integer":
            out += [("set integer: NULL values", lambda ref=ref: s.call(
                        set_int, ref, 1, None, *n_args), True),
                    ("set integer: below its min", lambda ref=ref: s.call(
                        set_int, ref, 1, (c_int32 * 1)(-(2 ** 31)), *n_args), True),
                    ("set integer: above its max", lambda ref=ref: s.call(
                        set_int, ref, 1, (c_int32 * 1)(2 ** 31 - 1), *n_args), True)]
    return out


def _odd_calls(s):
    """(label, () -> status, must_be_refused): NULL arrays, unknown value references, wrong
    types and counts, what may not be set, ranges, communication points off the instance's
    time, the functions these FMUs do not offer. Made in step mode (after one step)."""
    v3 = s.version == 3
    n_vars = len(s.md.modelVariables)
    real_out = s.names()[0]
    settable = s.names(causalities=("input",))
    out = []

    def add(label, fn, refused=True):
        out.append((label, fn, refused))

    def get_real(refs, n, values, n_values=None):
        n_values = n if n_values is None else n_values
        return (lambda: s.call("GetFloat64", refs, n, values, n_values)) if v3 else \
            (lambda: s.call("GetReal", refs, n, values))

    def set_real(refs, n, values):
        return (lambda: s.call("SetFloat64", refs, n, values, n)) if v3 else \
            (lambda: s.call("SetReal", refs, n, values))

    one = reals(0.0)
    add("get real: NULL value references", get_real(None, 1, one))
    add("get real: NULL values", get_real(vrs(s.vr[real_out]), 1, None))
    add("get real: none, NULL arrays", get_real(None, 0, None), refused=False)
    add("get real: value reference n_vars", get_real(vrs(n_vars), 1, one))
    add("get real: value reference 2^32 - 1", get_real(vrs(2 ** 32 - 1), 1, one))
    add("get real: a good and an unknown one", get_real(vrs(s.vr[real_out], n_vars + 7), 2,
                                                        reals(0.0, 0.0)))
    add("set real: an output", set_real(vrs(s.vr[real_out]), 1, reals(1.0)))
    add("set real: NULL values", set_real(vrs(s.vr[real_out]), 1, None))
    if settable:
        add("set real: NULL value references", set_real(None, 1, one))
        add("set real: an input", set_real(vrs(s.vr[settable[0]]), 1,
                                           reals(float(s.vars[settable[0]].start or 0.0))),
            refused=False)
    if v3:
        add("get real: nValues 2 for 1", get_real(vrs(s.vr[real_out]), 1, reals(0, 0), 2))
        add("get Float32", lambda: s.call("GetFloat32", vrs(s.vr[real_out]), 1,
                                          (ctypes.c_float * 1)(), 1))
        add("get Int64 of nothing", lambda: s.call("GetInt64", None, 0, None, 0), refused=False)
        add("get clock", lambda: s.call("GetClock", vrs(0), 1, (c_bool * 1)()))
        add("enter configuration mode", lambda: s.call("EnterConfigurationMode"))
        add("serialized state size", lambda: s.call("SerializedFMUStateSize", None,
                                                   byref(ctypes.c_size_t())))
        add("get state: NULL", lambda: s.call("GetFMUState", None))
        add("set state: NULL", lambda: s.call("SetFMUState", None))
        add("free state: NULL", lambda: s.call("FreeFMUState", None), refused=False)
        add("do step: NULL flags", lambda: s.call("DoStep", s.now, 1e-3, True, None, None,
                                                  None, None))
    else:
        add("get boolean of a Real", lambda: s.call("GetBoolean", vrs(s.vr[real_out]), 1,
                                                    (c_int32 * 1)()))
        add("get real status", lambda: s.call("GetRealStatus", 0, byref(c_double())))
        add("serialized state size", lambda: s.call("SerializedFMUstateSize", None,
                                                   byref(ctypes.c_size_t())))
        add("directional derivative", lambda: s.call("GetDirectionalDerivative", None, 0, None,
                                                     0, None, None))
        add("get state: NULL", lambda: s.call("GetFMUstate", None))
        add("set state: NULL", lambda: s.call("SetFMUstate", None))
        add("free state: NULL", lambda: s.call("FreeFMUstate", None), refused=False)
    add("debug logging: NULL categories", lambda: s.call("SetDebugLogging", True, 2, None))
    get_int = "GetInt32" if v3 else "GetInteger"
    set_int = "SetInt32" if v3 else "SetInteger"
    ints = [x.name for x in s.md.modelVariables if x.type == "Integer"]
    strings = [x.name for x in s.md.modelVariables if x.type == "String"]
    n_args = (1,) if v3 else ()
    add("get integer of a Real", lambda: s.call(get_int, vrs(s.vr[real_out]), 1,
                                                (c_int32 * 1)(), *n_args))
    add("get string of a Real", lambda: s.call("GetString", vrs(s.vr[real_out]), 1,
                                               (c_char_p * 1)(), *n_args))
    if ints:                                     # the plant's steps_per_beat: fixed, 2..10000
        ref = vrs(s.vr[ints[0]])
        add("get integer: NULL values", lambda: s.call(get_int, ref, 1, None, *n_args))
        add("set integer: NULL value references",
            lambda: s.call(set_int, None, 1, (c_int32 * 1)(64), *n_args))
        add("set integer: a fixed parameter in step mode",
            lambda: s.call(set_int, ref, 1, (c_int32 * 1)(64), *n_args))
    if strings:                                  # profile / shape: fixed parameters
        ref = vrs(s.vr[strings[0]])
        add("get string: NULL values", lambda: s.call("GetString", ref, 1, None, *n_args))
        add("set string: a fixed parameter in step mode",
            lambda: s.call("SetString", ref, 1, (c_char_p * 1)(b"0:0"), *n_args))
    for h in (0.0, -1e-3, math.nan, math.inf):
        add(f"do step: h = {h}", lambda h=h: s.step(s.now, h))
    for dt in (1e-6, -1e-3, 10.0, math.nan):
        add(f"do step: t off by {dt}", lambda dt=dt: s.step(s.now + dt, 1e-3))
    return out


@pytest.mark.parametrize("version,model", [(v, m) for v in VERSIONS for m in
                                           ("FwmavPlant", "FwmavController", "SpeedReference",
                                            "GustWind")],
                         ids=[f"fmi{v}-{m}" for v in VERSIONS for m in
                              ("FwmavPlant", "FwmavController", "SpeedReference", "GustWind")])
def test_bad_arguments_are_refused_as_the_python_fmu_refuses_them_and_change_nothing(version,
                                                                                     model):
    """Each odd call (in initialization mode those of the fixed Integer and String
    parameters, then in step mode): refused (fmiXError, one log line naming the function) or
    accepted as the Python FMU does, word for word; afterwards the instance steps on from
    where it was (within the 1e-9 s tolerance of its time) to exactly the outputs of an
    instance that never saw them."""
    answers, after, refused = {}, {}, {}
    for kind in KINDS:
        s = Session(kind, version, model, start=FLIGHT_START.get(model))
        assert s.enter_init() == OK
        calls = _odd_init_calls(s)
        answers[kind] = [(label, fn(), s.last) for label, fn, _ in calls]
        assert s.exit_init() == OK, s.last
        fly(s, 0, 1)
        s.now = STEP
        calls += _odd_calls(s)
        refused = {label: must for label, _, must in calls}
        answers[kind] += [(label, fn(), s.last) for label, fn, _ in calls[len(answers[kind]):]]
        assert s.step(STEP + 5e-10, STEP) == OK, s.last      # within the tolerance: taken
        after[kind] = fly(s, 2, 3)
        s.close()
    assert [a[0] for a in answers["portable"]] == [a[0] for a in answers["python"]]
    for mine, theirs in zip(answers["portable"], answers["python"]):
        assert mine == theirs
    for label, status, logged in answers["portable"]:
        if refused[label]:
            assert status == ERROR and len(logged) == 1 and logged[0].startswith("fmi"), \
                (label, status, logged)
        else:
            assert status == OK and logged == [], (label, status, logged)
    untouched = Session("portable", version, model, start=FLIGHT_START.get(model))
    untouched.init()
    fly(untouched, 0, 1)
    assert untouched.step(STEP, STEP) == OK
    assert np.array_equal(fly(untouched, 2, 3), after["portable"])
    untouched.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_values_at_the_bounds_are_taken_and_the_next_double_outside_refused(version):
    """Every Real with a min or max (the plant's parameters) and the Integer steps_per_beat:
    the bound itself is set, the next representable value beyond it is refused naming the
    variable and the range, and the variable keeps the value it had; as the Python FMU."""
    answers = {}
    for kind in KINDS:
        s = Session(kind, version, "FwmavPlant")
        s.enter_init()
        bounded = [v for v in s.md.modelVariables if v.type == "Real"
                   and (v.min is not None or v.max is not None)]
        rows = []
        for v in bounded:
            for bound, away in ((float(v.min), -math.inf), (float(v.max), math.inf)):
                rows.append(("at", v.name, bound, s.set_reals({v.name: bound}), s.last,
                             s.get_reals([v.name])))
                beyond = math.nextafter(bound, away)
                rows.append(("beyond", v.name, beyond, s.set_reals({v.name: beyond}), s.last,
                             s.get_reals([v.name])))
        for value in (1, 2, 10000, 10001):
            rows.append(("int", "steps_per_beat", value, s.set_int("steps_per_beat", value),
                         s.last, s.get_ints(["steps_per_beat"])))
        answers[kind] = rows
        s.close()
    assert answers["portable"] == answers["python"]
    rows = answers["portable"]
    assert len(rows) == 4 * 15 + 4                      # the plant's 15 bounded parameters
    for (what, name, value, status, logged, (held,)), previous in zip(rows, [None] + rows):
        if what == "at":
            assert status == OK and logged == [] and held == value, (name, value)
        elif what == "beyond":
            assert status == ERROR and len(logged) == 1, (name, value, logged)
            assert re.search(rf"{name} = \S+ is outside its range \[", logged[0]), logged
            assert held == previous[2]                       # the bound, kept
    assert [(r[3], r[5]) for r in rows[-4:]] == [(ERROR, [64]), (OK, [2]), (OK, [10000]),
                                                 (ERROR, [10000])]


@pytest.mark.parametrize("version", VERSIONS)
def test_nan_is_refused_at_the_set_and_never_reaches_an_output(version):
    """A NaN set is refused by the range check (checks.c fw_out_of_range tests finiteness
    first: NaN compares false with both bounds; issue 26, item 4), in the portable FMUs as
    in the Python ones, for every Real input and parameter of every model that has one,
    naming the variable; no output is ever NaN or infinite. (Before, the set returned fmiXOK
    and the models caught it at fmiXExitInitializationMode or the next step.)"""
    nan = math.nan
    for model in ("FwmavPlant", *CONTROLLERS, "GustWind"):
        for when in ("initialization", "step"):
            answers = {}
            for kind in KINDS:
                s = Session(kind, version, model)
                names = s.names(causalities=("input",) if when == "step" else
                                ("input", "parameter"))
                s.close()
                rows = []
                for name in names:
                    s = Session(kind, version, model)
                    if when == "step":
                        s.init()
                        accepted, set_logged = s.set_reals({name: nan}), s.last
                        failed = s.step(0.0, STEP)
                    else:
                        s.enter_init()
                        accepted, set_logged = s.set_reals({name: nan}), s.last
                        failed = s.exit_init()
                    logged = s.last
                    outputs = s.get_reals(s.names())
                    assert all(map(math.isfinite, outputs)), (kind, model, name, outputs)
                    rows.append((name, accepted, set_logged, failed, logged))
                    s.close()
                answers[kind] = rows
            assert answers["portable"] == answers["python"], (model, when)
            for name, accepted, set_logged, failed, logged in answers["portable"]:
                assert accepted == ERROR and f"{name} = nan: must be" in set_logged[0]
                assert failed == OK, (name, logged)


def _non_finite(values):
    return any(isinstance(v, float) and not math.isfinite(v) for v in values.values())


def _refused_at_the_set_as_by_the_python_fmu(version, model, values, when):
    """NaN and inf are refused at fmiXSetReal / fmi3SetFloat64 (issue 26, item 4): fmiXError
    and the same line from both kinds, naming the variable; the instance goes on (its
    initialisation, or its next step, succeeds with the value before)."""
    logged = {}
    for kind in KINDS:
        s = Session(kind, version, model)
        if when == "step":
            s.init()
        else:
            assert s.enter_init() == OK
        assert s.set_reals(values) == ERROR
        logged[kind] = s.last
        assert (s.step(0.0, STEP) if when == "step" else s.exit_init()) == OK, s.last
        s.close()
    assert logged["portable"] == logged["python"]
    (name, value), = values.items()
    assert len(logged["portable"]) == 1 and \
        f"{name} = {value!r}: must be a finite number" in logged["portable"][0], logged


BAD_PARAMETERS = [
    ("FwmavPlant", {"steps_per_beat": 3}, "steps_per_beat = 3: must be an even integer >= 2"),
    ("FwmavPlant", {"mass": math.nan}, "mass = nan: must be a finite number"),
    ("FwmavPlant", {"wind_x": math.inf}, "wind_x = inf: must be a finite number"),
    ("FwmavPlant", {"f": -1.5}, "f = -1.5 Hz: the stroke frequency must be > 0"),
    ("FwmavPlant", {"f": -0.1 - 0.2}, "f = -0.30000000000000004 Hz: the stroke frequency"),
    ("FwmavPlant", {"f": 0.0}, "f = 0.0 Hz: the stroke frequency must be > 0"),
    # f > 0 that underflows the mean tip speed: Plant.loads' FwmavError, a physics error
    ("FwmavPlant", {"f": 5e-324}, "initialisation failed: phi_amp = "),
    ("FwmavController", {"vx_ref": math.inf}, "vx_ref = inf: must be a finite number"),
    ("TrimController", {"u_mean": math.nan}, "u_mean = nan: must be a finite number"),
    ("FixedGainController", {"chi_mean": -math.inf}, "chi_mean = -inf: must be a finite number"),
    ("FwmavSampledLQR", {"psi": math.nan}, "psi = nan: must be a finite number"),
    ("SpeedReference", {"profile": "0:0, 1"}, "profile = '0:0, 1': breakpoint '1': expected"),
    ("SpeedReference", {"profile": "1:0, 0:1"}, "profile = '1:0, 0:1': breakpoint '0:1': time 0"),
    ("SpeedReference", {"profile": "0:0, it's\n"},
     "profile = \"0:0, it's\\n\": breakpoint \"it's\": expected 'time:value'"),
    ("SpeedReference", {"profile": "0:0,\x01 2:x\u00e9\u2028"},
     "profile = '0:0,\\x01 2:x\u00e9\\u2028': breakpoint '\\x01 2:x\u00e9': time and value"),
    ("SpeedReference", {"profile": "0:0, 1:1, 1e-5:2"},
     "profile = '0:0, 1:1, 1e-5:2': breakpoint '1e-5:2': time 1e-05 not after 1"),
    ("GustWind", {"shape": "triangle"}, "shape = 'triangle': must be one of"),
    ("GustWind", {"shape": "it's \"x\"\t"}, "shape = 'it\\'s \"x\"\\t': must be one of"),
    ("GustWind", {"shape": "step", "duration": -1.0}, "duration = -1.0 s: for a 'step' gust"),
    ("GustWind", {"shape": "one_minus_cosine"}, "duration = 0.0 s: for a 'one_minus_cosine'"),
]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model,start,expected", BAD_PARAMETERS,
                         ids=[f"{m}-{next(iter(s))}" for m, s, _ in BAD_PARAMETERS])
def test_a_bad_parameter_fails_initialization_with_an_error_naming_it(version, model, start,
                                                                      expected):
    """fmiXExitInitializationMode: fmiXError and one log line naming the variable and its
    value, the Python FMU's line exactly (a check of the slave's own without a prefix, an
    error of the physics after "initialisation failed: "; values as Python's repr); then the
    error state (a step is refused, the getters answer), and fmiXReset gives an instance that
    initialises with the defaults."""
    if _non_finite(start):
        return _refused_at_the_set_as_by_the_python_fmu(version, model, start, "initialization")
    logged = {}
    for kind in KINDS:
        s = Session(kind, version, model, start=start)
        assert s.enter_init() == OK
        assert s.exit_init() == ERROR
        logged[kind] = s.last
        assert s.step(0.0, STEP) == ERROR and "not allowed in state 'error'" in s.last[0]
        s.get_reals(s.names())
        assert s.call("Reset") == OK, s.last
        s.init()
        assert s.step(0.0, STEP) == OK, s.last
        s.close()
    assert len(logged["portable"]) == 1 and expected in logged["portable"][0], logged
    assert logged["portable"] == logged["python"]


WARNED = [("FwmavController", {"vx_ref": 2.5}), ("FwmavSampledLQR", {"vx_ref": -0.7}),
          ("FwmavPlant", {"wind_x": 30.0})]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model,inputs", WARNED, ids=[m for m, _ in WARNED])
def test_the_physics_warnings_reach_the_log_as_the_python_fmus(version, model, inputs):
    """A reference speed outside the schedule, an advance ratio outside the coefficient
    table: once, with status warning, the Python FMU's line (the schedule named by its file
    name: the Python FMU names the file it read, the portable one the data compiled in)."""
    warned = {}
    for kind in KINDS:
        s = Session(kind, version, model)
        s.init()
        s.warned.clear()
        statuses = []
        for k in range(40):
            values = dict(inputs)
            if model != "FwmavPlant":
                values["psi"] = 2 * math.pi * 24.0 * k * STEP
            assert s.set_reals(values) == OK
            statuses.append(s.step(k * STEP, STEP))
        warned[kind] = statuses, [_schedule_named_by_file(text) for text in s.warned
                                  if "this FMU was built from" not in text]
        s.close()
    assert warned["portable"] == warned["python"]
    statuses, lines = warned["portable"]
    assert set(statuses) <= {OK, WARNING}
    assert len(lines) == 1 and lines[0].startswith("<instance>: warning: t = 0 s: "), lines


def _schedule_named_by_file(text):
    """The schedule named by its file name: the Python FMU names the file it read, the
    portable one the data compiled in."""
    return re.sub(r"\((?:\S*/)?(\w+\.json)(?: \(in the FMU\))?\)", r"(\1)", text)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model,start", WARNED, ids=[m for m, _ in WARNED])
def test_the_physics_warnings_at_initialisation_read_as_the_python_fmus(version, model, start):
    """The same warnings given at fmiXExitInitializationMode (the values set before it):
    once, "<instance>: warning: initialisation: ...", the Python FMU's line."""
    warned = {}
    for kind in KINDS:
        s = Session(kind, version, model, start=start)
        s.init()
        warned[kind] = [_schedule_named_by_file(text) for text in s.warned
                        if "this FMU was built from" not in text]
        s.close()
    assert warned["portable"] == warned["python"]
    assert len(warned["portable"]) == 1, warned
    assert warned["portable"][0].startswith("<instance>: warning: initialisation: "), warned


STEP_ERRORS = [("FwmavPlant", {"f": 5e-324}, "<instance>: t = 0.014 s: phi_amp = "),
               ("FwmavPlant", {"phi0": math.nan}, "<instance>: t = 0.014 s: phi0 = nan: must"),
               ("FwmavPlant", {"f": -0.5}, "<instance>: t = 0.014 s: f = -0.5 Hz: the stroke"),
               ("FwmavController", {"psi": math.inf}, "<instance>: psi = inf: must be a finite"),
               ("FwmavSampledLQR", {"vx_mean": -math.inf}, "<instance>: vx_mean = -inf: must")]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model,inputs,expected", STEP_ERRORS,
                         ids=[f"{m}-{next(iter(i))}" for m, i, _ in STEP_ERRORS])
def test_a_step_error_reads_as_the_python_fmus(version, model, inputs, expected):
    """A step refused after seven good ones (t = 0.014 s): fmiXError and the Python FMU's line
    exactly: an error of the physics (Plant.advance's) after "t = <t:g> s: ", a check of the
    slave's own (require_finite) without a prefix. NaN and inf are refused at the set."""
    if _non_finite(inputs):
        return _refused_at_the_set_as_by_the_python_fmu(version, model, inputs, "step")
    logged = {}
    for kind in KINDS:
        s = Session(kind, version, model)
        s.init()
        for k in range(7):
            assert s.step(k * STEP, STEP) == OK, s.last
        assert s.set_reals(inputs) == OK, s.last
        assert s.step(7 * STEP, STEP) == ERROR
        logged[kind] = s.last
        s.close()
    assert logged["portable"] == logged["python"]
    assert len(logged["portable"]) == 1 and logged["portable"][0].startswith(expected), logged


def test_an_event_error_reads_as_the_python_fmus():
    """FMI 3.0 Event Mode: a controller's input NaN is refused at fmi3SetFloat64 with the
    same line in both kinds (checks.c), and the update then goes on with the value before."""
    logged = {}
    for kind in KINDS:
        s = Session(kind, 3, "FwmavController", events=True)
        s.init()
        for k in range(3):
            assert s.step(k * STEP, STEP) == OK, s.last
        assert s.call("EnterEventMode") == OK, s.last
        assert s.set_reals({"psi": math.nan}) == ERROR
        logged[kind] = s.last
        flags = [c_bool() for _ in range(5)] + [c_double()]
        assert s.call("UpdateDiscreteStates", *[byref(x) for x in flags]) == OK, s.last
        s.close()
    assert logged["portable"] == logged["python"]
    assert len(logged["portable"]) == 1 and logged["portable"][0].startswith(
        "fmi3SetFloat64: psi = nan: must be a finite number"), logged


# ---- FMI 3.0 steps: early return and events ----------------------------------------------------

@pytest.mark.parametrize("event_mode,early_return", [(False, False), (False, True), (True, False),
                                                    (True, True)])
def test_fmi3_plant_steps_return_and_flag_events_as_the_python_fmu(event_mode, early_return,
                                                                   tmp_path):
    """eventModeUsed x earlyReturnAllowed: the same earlyReturn, eventHandlingNeeded and
    lastSuccessfulTime step after step (50 ms steps over 0.4 s, the host going on from where
    each step ended, Event Mode at each event), psi and time to 1e-12."""
    rows = {}
    for kind in KINDS:
        from fmpy import extract
        from fmpy.fmi3 import FMU3Slave
        path = fmu_path(kind, 3, "FwmavPlant")
        md = read_description(path)
        slave = FMU3Slave(guid=md.guid,
                          unzipDirectory=extract(str(path), unzipdir=str(tmp_path / kind)),
                          modelIdentifier="FwmavPlant", instanceName="plant")
        slave.instantiate(loggingOn=False, eventModeUsed=event_mode,
                          earlyReturnAllowed=early_return)
        slave.enterInitializationMode(startTime=0.0)
        slave.exitInitializationMode()
        dll, c = slave.dll, slave.component
        if event_mode:
            assert dll.fmi3EnterStepMode(c) == OK
        refs = vrs(*[v.valueReference for v in md.modelVariables if v.name in ("psi", "time")])
        t, out = 0.0, []
        while t < 0.4 - 1e-9:
            flags = [c_bool(), c_bool(), c_bool(), c_double()]
            assert dll.fmi3DoStep(c, t, 0.05, True, *[byref(f) for f in flags]) == OK
            values = reals(0.0, 0.0)
            assert dll.fmi3GetFloat64(c, refs, 2, values, 2) == OK
            out.append((flags[0].value, flags[1].value, flags[2].value, flags[3].value,
                        *values))
            t = flags[3].value if flags[2].value else t + 0.05
            if flags[0].value:
                assert dll.fmi3EnterEventMode(c) == OK
                assert dll.fmi3UpdateDiscreteStates(c, *[None] * 6) == OK
                assert dll.fmi3EnterStepMode(c) == OK
        slave.freeInstance()
        rows[kind] = np.array(out, float)
    a, b = rows["portable"], rows["python"]
    assert a.shape == b.shape and np.array_equal(a[:, :3], b[:, :3])
    np.testing.assert_allclose(a[:, 3:], b[:, 3:], rtol=1e-12, atol=0)
    assert np.any(a[:, 0]) == event_mode and np.any(a[:, 2]) == early_return


# ---- FMU states, reset ---------------------------------------------------------------------------

@pytest.mark.parametrize("version,model", CASES, ids=CASE_IDS)
def test_fmu_state_round_trips_also_across_reset(version, model):
    """A state taken after 40 steps and set again (also after fmi2Reset / fmi3Reset, and
    after the instance flew on) replays the next 40 steps exactly; a state taken again into
    the same FMU-state pointer replaces it; a state taken before initialisation puts the
    instance back in Instantiated, from which it initialises and flies the first run again."""
    s = Session("portable", version, model, start=FLIGHT_START.get(model))
    before_init = s.get_state()
    s.init()
    first = fly(s, 0, 40)
    state = s.get_state()
    second = fly(s, 40, 40)
    assert np.ptp(np.vstack([first, second]), axis=0).max() > 0     # it did something
    assert s.set_state(state) == OK, s.last
    assert np.array_equal(fly(s, 40, 40), second)
    assert s.call("Reset") == OK
    assert s.set_state(state) == OK, s.last                 # after reset
    assert np.array_equal(fly(s, 40, 40), second)
    s.get_state(into=state)                                 # overwritten: now at step 80
    third = fly(s, 80, 20)
    assert s.set_state(state) == OK
    assert np.array_equal(fly(s, 80, 20), third)
    assert s.set_state(before_init) == OK
    assert s.enter_init() == OK, s.last                     # Instantiated again
    assert s.exit_init() == OK, s.last
    assert np.array_equal(fly(s, 0, 40), first)
    assert s.free_state(state) == OK and state.value is None
    s.close()                                               # frees before_init itself


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("version", [2, 3])
def test_a_state_of_another_instance_is_refused_and_stays_its_owners(kind, version):
    """Set or free an FMU state through an instance that did not make it: fmi2Error /
    fmi3Error with one line, nothing touched (a free through the wrong instance used to leave
    the owner's list pointing at freed memory); the owner still sets and frees it."""
    a, b = (Session(kind, version, "SpeedReference") for _ in range(2))
    for s in (a, b):
        s.init()
    state = a.get_state()
    name = "FMUState" if version == 3 else "FMUstate"
    assert b.set_state(state) == ERROR
    assert b.last == [f"fmi{version}Set{name}: not an FMU state of this instance (one its "
                      f"fmi{version}Get{name} made and fmi{version}Free{name} has not freed; a "
                      "state of another instance is refused)"]
    assert b.free_state(state) == ERROR and state.value is not None
    assert "not an FMU state of this instance" in b.last[0]
    assert b.get_state(into=None) is not None                 # b's own states still work
    with pytest.raises(AssertionError):
        b.get_state(into=state)                               # overwriting a's: refused
    assert a.set_state(state) == OK, a.last
    assert a.free_state(state) == OK and state.value is None
    assert a.set_state(state) == ERROR                        # NULL now
    for s in (a, b):
        s.close()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("version", [2, 3])
def test_a_state_passed_to_free_in_place_of_its_address_is_freed(kind, version):
    """fmusim 0.0.39 (FMIUtil.c) passes the FMU state itself to fmi2FreeFMUstate /
    fmi3FreeFMUState where its address belongs; a state of ours cannot hold a host's
    variable, so the layer frees that state (OK: fmusim stops at a warning) and says so in
    the log when logging is on. The state is gone after (setting it is refused), the
    instance goes on, and the standard call still frees a second state."""
    s = Session(kind, version, "SpeedReference")
    s.init()
    first, second = s.get_state(), s.get_state()
    name = "FMUState" if version == 3 else "FMUstate"
    as_address = ctypes.cast(first, ctypes.POINTER(c_void_p))   # the state, not its address
    assert s.call(f"Free{name}", as_address) == OK, s.last
    assert first.value is not None                            # the host's pointer as it was
    assert s.set_state(first) == ERROR and "not an FMU state of this instance" in s.last[0]
    assert s.set_state(second) == OK, s.last
    assert s.free_state(second) == OK and second.value is None
    assert s.call(f"Free{name}", byref(c_void_p(12345))) == ERROR  # a pointer to no state of ours
    s.close()


@pytest.mark.parametrize("version,model", CASES, ids=CASE_IDS)
def test_reset_restores_the_start_values_and_a_rerun_is_the_first_run(version, model):
    """Fly, reset, set the host's start values again, fly: the same numbers. After the reset
    every variable holds what a fresh instance holds (the modelDescription's start values,
    not the last run's), and a run with changed values does not leak into the next one."""
    start = dict(FLIGHT_START.get(model, {}))
    s = Session("portable", version, model, start=start)
    s.init()
    at_init = s.get_reals(s.names())
    first = fly(s, 0, 60)
    assert s.call("Reset") == OK
    s.enter_init()
    fresh = Session("portable", version, model)
    fresh.enter_init()
    reals_, ints, strings = (s.names(("Real",), ("input", "parameter", "output")),
                             s.names(("Integer",), ("parameter",)),
                             s.names(("String",), ("parameter",)))
    assert s.get_reals(reals_) == fresh.get_reals(reals_)
    assert s.get_ints(ints) == fresh.get_ints(ints)
    assert s.get_strings(strings) == fresh.get_strings(strings)
    fresh.close()
    assert s.call("Reset") == OK
    s.apply_start()
    s.init()
    assert np.array_equal(fly(s, 0, 60), first)
    # a run with other values, then the defaults again
    other = {"FwmavPlant": {"mass": 0.002}, "SpeedReference": {"profile": "0:0.2"},
             "GustWind": {"shape": "step", "amplitude_x": -0.2}}.get(
                 model, {"vx_ref": 0.3, "chi_mean": 1.3})     # a controller: acts on them at
    # initialisation (the trim of 0.3 m/s), and on chi_mean, which fly() leaves, after
    assert s.call("Reset") == OK
    s.apply_start()
    for name, value in other.items():
        s.inst.set(name, value)
    s.init()
    changed = np.vstack([s.get_reals(s.names()), fly(s, 0, 60)])
    assert not np.array_equal(changed, np.vstack([at_init, first]))
    assert s.call("Reset") == OK
    s.apply_start()
    s.init()
    assert s.get_reals(s.names()) == at_init
    assert np.array_equal(fly(s, 0, 60), first)
    s.close()


# ---- threads (a bare ctypes host) and reloads (fmpy's binding) ------------------------------

def _slave(version, path, folder, name):
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave
    md = read_description(path)
    slave = (FMU3Slave if version == 3 else FMU2Slave)(
        guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=name)
    slave.instantiate(loggingOn=False)
    if version == 3:
        slave.enterInitializationMode(startTime=0.0)
    else:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
    return slave, {v.name: v.valueReference for v in md.modelVariables}


class Bare:
    """An FMU binary through ctypes alone (its own dlopen, dlclose at :meth:`unload`): the
    few calls a host flying it needs, no Python between them (fmpy's binding costs more
    Python per instance than the flight below: the threads would wait for the GIL)."""

    def __init__(self, version, model, folder, md, name):
        import _ctypes
        self._dlclose = _ctypes.dlclose
        self.v3 = version == 3
        platform = "x86_64-linux" if self.v3 else "linux64"
        self.lib = lib = ctypes.CDLL(str(Path(folder) / "binaries" / platform / f"{model}.so"))
        p, u32p, dp = c_void_p, ctypes.POINTER(c_uint32), ctypes.POINTER(c_double)
        size, flag = ctypes.c_size_t, (c_bool if self.v3 else ctypes.c_int)
        pre = "fmi3" if self.v3 else "fmi2"
        signatures = {"EnterInitializationMode": [p], "ExitInitializationMode": [p],
                      "Terminate": [p], "FreeInstance": [p],
                      "GetReal": [p, u32p, size, dp], "SetReal": [p, u32p, size, dp],
                      "SetString": [p, u32p, size, ctypes.POINTER(c_char_p)],
                      "DoStep": [p, c_double, c_double, flag]}
        if self.v3:
            signatures.update({"GetReal": [p, u32p, size, dp, size],
                               "SetReal": [p, u32p, size, dp, size],
                               "SetString": [p, u32p, size, ctypes.POINTER(c_char_p), size],
                               "DoStep": [p, c_double, c_double, c_bool] + [p] * 4,
                               "EnterInitializationMode": [p, c_bool, c_double, c_double,
                                                           c_bool, c_double]})
        self.f = {}
        for name_, args in signatures.items():
            c_name = pre + {"GetReal": "GetFloat64", "SetReal": "SetFloat64"}.get(name_, name_) \
                if self.v3 else pre + name_
            fn = getattr(lib, c_name)
            fn.argtypes, fn.restype = args, (None if name_ == "FreeInstance" else ctypes.c_int)
            self.f[name_] = fn
        resources = Path(folder) / "resources"
        if self.v3:
            fn = lib.fmi3InstantiateCoSimulation
            fn.restype = c_void_p
            fn.argtypes = [c_char_p, c_char_p, c_char_p, c_bool, c_bool, c_bool, c_bool, p,
                           size, p, p, p]
            self.c = fn(name.encode(), md.guid.encode(), f"{resources}/".encode(), False, False,
                        False, False, None, 0, None, None, None)
        else:
            from fmpy.fmi2 import fmi2CallbackFunctions
            self._callbacks = fmi2CallbackFunctions()      # no logger: errors to stderr
            fn = lib.fmi2Instantiate
            fn.restype = c_void_p
            fn.argtypes = [c_char_p, ctypes.c_int, c_char_p, c_char_p, p, ctypes.c_int,
                           ctypes.c_int]
            self.c = fn(name.encode(), 1, md.guid.encode(), resources.as_uri().encode(),
                        ctypes.cast(byref(self._callbacks), p), 0, 0)
        assert self.c, f"{model}: instantiation failed"
        self.refs = {v.name: v.valueReference for v in md.modelVariables}
        self.flags = [byref(x) for x in (c_bool(), c_bool(), c_bool(), c_double())]

    def call(self, name, *args):
        status = self.f[name](self.c, *args)
        assert status in (OK, WARNING), (name, status)

    def init(self):
        if self.v3:
            self.call("EnterInitializationMode", False, 0.0, 0.0, False, 0.0)
        else:
            assert self.lib.fmi2SetupExperiment(ctypes.c_void_p(self.c), 0, c_double(0.0),
                                                c_double(0.0), 0, c_double(0.0)) == OK
            self.call("EnterInitializationMode")

    def getter(self, names, values):
        fn, c, refs, n = self.f["GetReal"], self.c, vrs(*[self.refs[x] for x in names]), len(names)
        return (lambda: fn(c, refs, n, values, n)) if self.v3 else (lambda: fn(c, refs, n, values))

    def setter(self, names, values):
        fn, c, refs, n = self.f["SetReal"], self.c, vrs(*[self.refs[x] for x in names]), len(names)
        return (lambda: fn(c, refs, n, values, n)) if self.v3 else (lambda: fn(c, refs, n, values))

    def stepper(self):
        fn, c, flags = self.f["DoStep"], self.c, self.flags
        return (lambda t, h: fn(c, t, h, True, *flags)) if self.v3 else \
            (lambda t, h: fn(c, t, h, True))

    def set_string(self, name, text):
        args = (vrs(self.refs[name]), 1, (c_char_p * 1)(text.encode())) + ((1,) if self.v3 else ())
        self.call("SetString", *args)

    def unload(self):
        self.call("Terminate")
        self.f["FreeInstance"](self.c)
        self._dlclose(self.lib._handle)


LOOP_STEPS = 100
MEANS = ("psi", "u_mean", "w_mean", "q_mean", "chi_mean", "vx_mean", "vz_mean")
CONTROLS = ("f", "phi0", "alpha0")
RECORDED = ("psi", "vx", "vz", "chi", "X")


def closed_loop(version, folders, descriptions, tag):
    """The plant, FwmavController and SpeedReference (portable) flown together by hand at
    1 ms, Gauss-Seidel, the reference stepping up to 0.5 m/s: the plant's and the
    controller's outputs at every step."""
    plant, ctl, ref = (Bare(version, m, folders[m], descriptions[m], f"{m}{tag}")
                       for m in ("FwmavPlant", "FwmavController", "SpeedReference"))
    ref.set_string("profile", "0:0, 0.02:0, 0.06:0.5, 1:0.5")
    for s in (plant, ctl, ref):
        s.init()
        s.call("ExitInitializationMode")
    controller_in = reals(*[0.0] * (1 + len(MEANS)))      # vx_ref, then the plant's means
    means = (c_double * len(MEANS)).from_buffer(controller_in, ctypes.sizeof(c_double))
    command, recorded = reals(*[0.0] * len(CONTROLS)), reals(*[0.0] * len(RECORDED))
    calls = [ref.getter(["vx_ref"], controller_in), plant.getter(MEANS, means),
             ctl.setter(["vx_ref", *MEANS], controller_in)]
    then = [ctl.getter(CONTROLS, command), plant.setter(CONTROLS, command)]
    step_ref, step_ctl, step_plant = ref.stepper(), ctl.stepper(), plant.stepper()
    get_recorded = plant.getter(RECORDED, recorded)
    rows, h = [], 1e-3
    for k in range(LOOP_STEPS):
        t = k * h
        statuses = [call() for call in calls] + [step_ref(t, h), step_ctl(t, h)] + \
            [call() for call in then] + [step_plant(t, h), get_recorded()]
        assert not any(statuses), (tag, k, statuses)
        rows.append([*recorded, *command, controller_in[0]])
    for s in (plant, ctl, ref):
        s.unload()
    return np.array(rows)


@pytest.fixture(scope="module")
def extracted_portable(tmp_path_factory):
    """{version: ({model: extraction folder}, {model: model description})}"""
    from fmpy import extract
    out = tmp_path_factory.mktemp("portable")
    return {v: ({m: extract(str(fmu_path("portable", v, m)), unzipdir=str(out / f"{v}{m}"))
                 for m in MODELS},
                {m: read_description(fmu_path("portable", v, m)) for m in MODELS})
            for v in VERSIONS}


@pytest.mark.parametrize("version", VERSIONS)
def test_eight_threads_fly_fifty_closed_loops_each_as_one_alone(version, extracted_portable):
    """8 threads released together, each flying 50 closed loops of its own instances (three
    binaries loaded, used and unloaded from every thread; ctypes releases the GIL in each
    call, so the C runs in parallel): every run equals the lone run, bit for bit."""
    folders, descriptions = extracted_portable[version]
    alone = closed_loop(version, folders, descriptions, "alone")
    assert np.ptp(alone[:, len(RECORDED)]) > 1e-4         # the controller acted (f moved)
    barrier, results, failures = threading.Barrier(8), {}, []

    def worker(w):
        try:
            barrier.wait()
            results[w] = [closed_loop(version, folders, descriptions, f"{w}_{r}")
                          for r in range(50)]
        except Exception as exc:                          # pragma: no cover - reported below
            failures.append(f"thread {w}: {exc!r}")

    threads = [threading.Thread(target=worker, args=(w,)) for w in range(8)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(300)
    assert not failures and sorted(results) == list(range(8)), failures
    differing = [(w, r) for w, runs in results.items() for r, rows in enumerate(runs)
                 if not np.array_equal(rows, alone)]
    assert not differing, f"{len(differing)} of 400 runs differ from the lone run: {differing[:5]}"


def _mapped(path):
    """Is the file at ``path`` mapped into this process (a loaded library)?"""
    real = str(Path(path).resolve())
    return any(line.rstrip().endswith(real)
               for line in Path("/proc/self/maps").read_text().splitlines())


@pytest.mark.parametrize("version", VERSIONS)
def test_instantiate_free_cycles_unload_and_reload_the_binary(version, tmp_path):
    """100 cycles of fmpy's FMU2Slave / FMU3Slave on a fresh extraction: load, instantiate,
    initialise, 20 steps, read, terminate, free (fmpy's freeLibrary): the binary is unmapped
    after each free (nothing of it stays loaded) and each cycle flies the first one's
    numbers; the plant and the reference take turns."""
    from fmpy import extract
    cycles = {}
    for model in ("FwmavPlant", "SpeedReference"):
        path = fmu_path("portable", version, model)
        folder = extract(str(path), unzipdir=str(tmp_path / model))
        platform = "x86_64-linux" if version == 3 else "linux64"
        binary = Path(folder) / "binaries" / platform / f"{model}.so"
        cycles[model] = (path, folder, binary)
    seen = {}
    for k in range(100):
        model = ("FwmavPlant", "SpeedReference")[k % 2]
        path, folder, binary = cycles[model]
        assert not _mapped(binary), f"cycle {k}: {binary.name} still loaded"
        slave, vr = _slave(version, path, folder, f"cycle{k}")
        assert _mapped(binary)
        slave.exitInitializationMode()
        for i in range(20):
            slave.doStep(i * 1e-3, 1e-3)
        out = (slave.getFloat64 if version == 3 else slave.getReal)(
            [vr["psi"], vr["vx"]] if model == "FwmavPlant" else [vr["vx_ref"]])
        slave.terminate()
        slave.freeInstance()
        assert seen.setdefault(model, out) == out, f"cycle {k}"
    assert not any(_mapped(b) for _, _, b in cycles.values())
    assert seen["FwmavPlant"][0] > 0


# ---- the orchestrator ----------------------------------------------------------------------------

RUNS = [
    ("speed_profile", {}),
    ("speed_profile", {"fmi_version": 3}),
    ("speed_profile", {"stepping": "fixed", "step": 1e-3, "stop_time": 3.0}),
    ("speed_profile", {"stepping": "fixed", "step": 1e-3, "stop_time": 3.0, "fmi_version": 3}),
    ("gust_step_hover", {}),
    ("gust_step_hover", {"fmi_version": 3}),
    ("sampled_lqr", {}),
    ("sampled_lqr", {"fmi_version": 3}),
    ("fixed_gain", {}),
    ("fixed_gain", {"fmi_version": 3}),
]
ORCHESTRATOR_RTOL = 1e-9


def _run_id(run):
    name, overrides = run
    return "-".join([name, f"fmi{overrides.get('fmi_version', 2)}",
                     overrides.get("stepping", "events")])


@pytest.mark.parametrize("name,overrides", RUNS, ids=[_run_id(r) for r in RUNS])
def test_the_orchestrator_flies_the_same_numbers_with_the_portable_fmus(name, overrides):
    """run_scenario with fmu_kind "portable" and "python": both complete, on the same
    communication points (event stepping: the plant's crossings, to 1e-12 s), every recorded
    column within 1e-9 of its largest magnitude (measured: 2e-12 at most, in event
    stepping where the crossings' rounding differs; 1e-16 at a fixed 1 ms step). FMI 3.0
    with event stepping uses Event Mode and early return."""
    from fwmav_cosim.master import run_scenario
    from fwmav_cosim.scenario import load_scenario, with_overrides
    results = {}
    for kind in KINDS:
        scenario = with_overrides(load_scenario(name, fmu_dir=[FMU_DIR], fmu_kind=kind),
                                  **overrides)
        paths = [Path(spec.path).resolve() for spec in scenario.fmus.values()]
        assert all((PORTABLE_DIR in p.parents) == (kind == "portable") for p in paths), paths
        results[kind] = run_scenario(scenario)
        assert results[kind].status == "completed", results[kind].message
    mine, theirs = results["portable"], results["python"]
    assert mine.columns == theirs.columns and mine.n_steps == theirs.n_steps
    assert mine.time.shape == theirs.time.shape
    np.testing.assert_allclose(mine.time, theirs.time, rtol=0, atol=1e-12)
    scale = np.max(np.abs(theirs.data), axis=0)
    error = np.max(np.abs(mine.data - theirs.data), axis=0)
    rel = np.where(scale > 0, error / np.where(scale > 0, scale, 1.0), error)
    worst = int(np.argmax(rel))
    print(f"{_run_id((name, overrides))}: largest error {rel[worst]:.3g} of its column's "
          f"largest magnitude, in {mine.columns[worst]}")   # pytest -rP shows it
    assert rel[worst] <= ORCHESTRATOR_RTOL, (f"column {mine.columns[worst]}: {rel[worst]:.3g} "
                                             "of its largest magnitude")
    assert np.ptp(theirs.column("controller.f")) > 0.01          # it flew something
