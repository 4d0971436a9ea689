"""The FMUs in other hosts: fresh ``fmpy simulate`` processes, a native C host with a bare
environment, fmu_manipulation_toolbox's container, valgrind, and many load/free cycles.

Every check runs the built FMUs in fmus/ (skipped, with the reason, if they are not built)
in separate processes, because what is tested is how a process that loads them ends.
"""
import os
import re
import shutil
import subprocess
import sys
import sysconfig
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = ROOT / "fmus"
NAMES = ("FwmavPlant", "FwmavController", "TrimController", "FixedGainController",
         "FwmavSampledLQR", "SpeedReference", "GustWind")
HOST_SOURCE = Path(__file__).resolve().parent / "native_host" / "cosim_host.c"
BIN = Path(sysconfig.get_path("scripts"))
BARE_ENV = {"PATH": "/usr/bin:/bin"}        # no venv on PATH, no LD_PRELOAD, no PYTHONHOME

missing = [n for n in NAMES if not (FMU_DIR / f"{n}.fmu").is_file()]
pytestmark = pytest.mark.skipif(bool(missing), reason=f"FMUs not built in {FMU_DIR} "
                                f"(missing: {', '.join(missing)}); run build.py first")


def _simulate(name):
    run = subprocess.run([str(BIN / "fmpy"), "simulate", str(FMU_DIR / f"{name}.fmu"),
                          "--stop-time", "0.2", "--output-file", os.devnull],
                         capture_output=True, text=True, timeout=300)
    return run.returncode, run.stderr[-2000:]


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_simulate_exits_0_in_20_fresh_processes(name):
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(_simulate, [name] * 20))
    failures = [(code, err) for code, err in results if code != 0]
    assert not failures, f"{len(failures)}/20 runs failed; first: {failures[0]}"


def test_200_instantiate_free_cycles_then_a_normal_exit():
    """fmpy's freeInstance also unloads the binary (dlclose) each time; the process then
    ends through the interpreter's own teardown."""
    script = """if True:
        import sys
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        path = sys.argv[1]
        md = read_model_description(path)
        folder = extract(path)
        for i in range(200):
            slave = FMU2Slave(guid=md.guid, unzipDirectory=folder, instanceName=f"plant{i}",
                              modelIdentifier=md.coSimulation.modelIdentifier)
            slave.instantiate()
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            slave.exitInitializationMode()
            slave.doStep(0.0, 1e-3)
            slave.terminate()
            slave.freeInstance()
        print("cycles done")
    """
    run = subprocess.run([sys.executable, "-c", script, str(FMU_DIR / "FwmavPlant.fmu")],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0 and "cycles done" in run.stdout, run.stderr[-3000:]


def test_a_bad_parameter_is_fmi2Error_with_its_name_not_fatal(tmp_path):
    run = subprocess.run([str(BIN / "fmpy"), "simulate", str(FMU_DIR / "FwmavPlant.fmu"),
                          "--stop-time", "0.1", "--start-values", "mass", "-1"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 1
    assert "failed with status 3 (error)" in run.stderr, run.stderr[-2000:]
    logged = [line for line in run.stdout.splitlines() if line.startswith("[ERROR]")]
    # refused at fmi2SetReal: below the modelDescription's min (issue 18), naming mass
    assert len(logged) == 1 and "mass = -1 is outside its range" in logged[0], run.stdout[-2000:]


# ---- a native host ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def native_host(tmp_path_factory):
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if not cc:
        pytest.skip("no C compiler (cc or gcc): the native-host tests need one")
    import fmpy
    exe = tmp_path_factory.mktemp("host") / "cosim_host"
    subprocess.run([cc, "-O2", "-std=c11", f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o",
                    str(exe), str(HOST_SOURCE), "-ldl"], check=True, capture_output=True)
    return exe


RECORDED = ("vx_mean", "vz_mean", "chi_mean", "u_mean", "w_mean", "q_mean", "vx", "psi")


def _wiring(scenario, folder):
    """The native host's wiring file for ``scenario`` (value references from the FMUs)."""
    from fmpy import extract, read_model_description
    from fwmav_cosim.master import gauss_seidel_order
    from fwmav_cosim.scenario import effective_start
    roles = gauss_seidel_order(scenario.fmus)
    lines, variables = [], {}
    for role in roles:
        spec = scenario.fmus[role]
        md = read_model_description(str(spec.path))
        variables[role] = {v.name: v for v in md.modelVariables}
        unzipped = extract(str(spec.path), unzipdir=str(folder / role))
        lines.append(f"fmu {unzipped} {md.coSimulation.modelIdentifier} {md.guid} {role}")
        for name, value in effective_start(spec, md).items():
            var = variables[role][name]
            lines.append(f"start {roles.index(role)} {'s' if var.type == 'String' else 'r'} "
                         f"{var.valueReference} {value}")
    for c in scenario.connections:
        lines.append(f"conn {roles.index(c.src_role)} {variables[c.src_role][c.src_var].valueReference}"
                     f" {roles.index(c.dst_role)} {variables[c.dst_role][c.dst_var].valueReference}")
    for name in RECORDED:
        lines.append(f"record {roles.index('plant')} {variables['plant'][name].valueReference} "
                     f"plant.{name}")
    lines.append(f"run {scenario.start_time!r} {scenario.stop_time!r} {scenario.step!r}")
    path = folder / "wiring.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_native_host_closed_loop_equals_the_orchestrators_jacobi_run(native_host, tmp_path):
    from fwmav_cosim.master import run_scenario
    from fwmav_cosim.scenario import load_scenario, resolve_scenario_path, with_overrides
    scenario = with_overrides(load_scenario(resolve_scenario_path("speed_profile"), fmu_dir=FMU_DIR,
                                            fmu_kind="python"),
                              algorithm="jacobi", step=1e-3, stop_time=3.0, stepping="fixed")
    wiring = _wiring(scenario, tmp_path)
    run = subprocess.run([str(native_host), str(wiring)], env=BARE_ENV, capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    host = np.genfromtxt(run.stdout.splitlines(), delimiter=",", names=True)
    reference = run_scenario(scenario)
    assert reference.status == "completed" and len(host) == len(reference.time) == 3001
    np.testing.assert_array_equal(host["time"], reference.time)
    for name in RECORDED:
        np.testing.assert_allclose(host[f"plant{name}"], reference.column(f"plant.{name}"),
                                   rtol=0, atol=1e-9, err_msg=name)
    # the loop did fly: the wing phase advanced about 3 s x 24 Hz x 2 pi
    assert 400 < host["plantpsi"][-1] < 500


def test_ctrl_c_in_a_c_host_ends_it_as_without_our_fmus(native_host, tmp_path):
    """SIGINT to a C host flying the Python FMUs, whose interpreter the layer started: the
    host ends by SIGINT, its own default, as it would without our FMUs. A library imported
    into that interpreter installs Python's SIGINT handler; before, the layer re-armed
    Python's flag, so the interrupt cut the next FMU's step short, then the next, and the
    host flew on or ended as an FMU's failure."""
    import signal
    import time
    from fwmav_cosim.scenario import load_scenario, resolve_scenario_path, with_overrides
    scenario = with_overrides(load_scenario(resolve_scenario_path("speed_profile"),
                                            fmu_dir=FMU_DIR, fmu_kind="python"),
                              algorithm="jacobi", step=1e-3, stop_time=18.0, stepping="fixed")
    wiring = _wiring(scenario, tmp_path)
    host = subprocess.Popen([str(native_host), str(wiring)], env=BARE_ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        first = host.stdout.readline()          # the header: the FMUs are instantiated
        assert first.startswith("time"), host.stderr.read()[-3000:]
        time.sleep(1.0)
        caught = re.search(r"SigCgt:\s*([0-9a-f]+)", Path(f"/proc/{host.pid}/status").read_text())
        host.send_signal(signal.SIGINT)
        out, err = host.communicate(timeout=120)
    finally:
        if host.poll() is None:
            host.kill()
    python_caught = caught is not None and int(caught[1], 16) & (1 << (signal.SIGINT - 1))
    print(f"\nPython's SIGINT handler installed in the C host: {bool(python_caught)}")
    assert host.returncode == -signal.SIGINT, (host.returncode, err[-3000:])
    assert err.count("interrupted: KeyboardInterrupt") <= 1, err[-3000:]


def _host_instantiate_error(native_host, tmp_path, env, executable=None):
    """Run the host with one plant only; return (exit code, stderr). ``executable``
    replaces the Python recorded in the FMU's resources/fwmav_python.cfg."""
    from fmpy import extract, read_model_description
    md = read_model_description(str(FMU_DIR / "FwmavPlant.fmu"))
    unzipped = extract(str(FMU_DIR / "FwmavPlant.fmu"), unzipdir=str(tmp_path / "plant"))
    if executable is not None:
        cfg = Path(unzipped) / "resources" / "fwmav_python.cfg"
        cfg.write_text(re.sub(r"(?m)^executable=.*$", f"executable={executable}", cfg.read_text()))
    wiring = tmp_path / "wiring.txt"
    wiring.write_text(f"fmu {unzipped} FwmavPlant {md.guid} plant\nrun 0 0.01 0.001\n")
    run = subprocess.run([str(native_host), str(wiring)], env={**BARE_ENV, **env},
                         capture_output=True, text=True, timeout=300)
    return run.returncode, run.stderr


def test_native_host_with_a_missing_python_gets_null_and_one_clear_line(native_host, tmp_path):
    code, err = _host_instantiate_error(native_host, tmp_path,
                                        {"FWMAV_PYTHON": str(tmp_path / "no" / "python3")})
    assert code == 5, err                   # the host's code for "fmi2Instantiate returned NULL"
    messages = [line for line in err.splitlines() if line.startswith("[plant]")]
    assert len(messages) == 1, err
    assert "FWMAV_PYTHON" in messages[0] and str(tmp_path / "no" / "python3") in messages[0]


def test_native_host_with_a_moved_recorded_python_gets_null_and_one_clear_line(native_host,
                                                                               tmp_path):
    """The recorded interpreter is gone (a deleted venv): no abort inside Py_Initialize."""
    code, err = _host_instantiate_error(native_host, tmp_path, {},
                                        executable=str(tmp_path / "gone" / "bin" / "python"))
    assert code == 5, err
    messages = [line for line in err.splitlines() if line.startswith("[plant]")]
    assert len(messages) == 1 and "does not exist" in messages[0], err
    assert "set FWMAV_PYTHON" in messages[0]


def test_native_host_with_a_python_lacking_packages_names_what_is_missing(native_host, tmp_path):
    bare = tmp_path / "bare-venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(bare)], check=True)
    code, err = _host_instantiate_error(native_host, tmp_path,
                                        {"FWMAV_PYTHON": str(bare / "bin" / "python")})
    assert code == 5, err
    assert re.search(r"No module named '(pythonfmu|numpy)'", err), err
    assert "set FWMAV_PYTHON" in err and str(bare / "bin" / "python") in err, err
    assert "Traceback" not in err


# ---- fmu_manipulation_toolbox's container ----------------------------------------------------

CONTAINER_LINKS = """rule;from_fmu;from_port;to_fmu;to_port
FMU;FwmavController.fmu;;;
FMU;FwmavPlant.fmu;;;
FMU;SpeedReference.fmu;;;
LINK;SpeedReference.fmu;vx_ref;FwmavController.fmu;vx_ref
{plant_links}
LINK;FwmavController.fmu;f;FwmavPlant.fmu;f
LINK;FwmavController.fmu;phi0;FwmavPlant.fmu;phi0
LINK;FwmavController.fmu;alpha0;FwmavPlant.fmu;alpha0
OUTPUT;FwmavPlant.fmu;vx_mean;;vx_mean
OUTPUT;FwmavPlant.fmu;chi_mean;;chi_mean
OUTPUT;SpeedReference.fmu;vx_ref;;vx_ref
OUTPUT;FwmavController.fmu;chi_ref;;chi_ref
"""


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_fmucontainer_closed_loop_tracks_like_speed_profile(tmp_path, fmi_version):
    """The FMI 2.0 FMUs, and the FMI 3.0 ones (fmus/fmi3/) inside the same FMI 2.0
    container: any FMI 2.0 host then flies the FMI 3.0 builds (at the container's step)."""
    fmucontainer = shutil.which("fmucontainer", path=str(BIN)) or shutil.which("fmucontainer")
    if not fmucontainer:
        pytest.skip("fmucontainer (pip: fmu_manipulation_toolbox) is not installed")
    source = FMU_DIR / "fmi3" if fmi_version == 3 else FMU_DIR
    for name in ("FwmavPlant", "FwmavController", "SpeedReference"):
        if not (source / f"{name}.fmu").is_file():
            pytest.skip(f"{source / name}.fmu not built")
        shutil.copy(source / f"{name}.fmu", tmp_path)
    plant_links = "\n".join(f"LINK;FwmavPlant.fmu;{v};FwmavController.fmu;{v}" for v in
                            ("u_mean", "w_mean", "q_mean", "chi_mean", "vx_mean", "vz_mean", "psi"))
    (tmp_path / "closed_loop.csv").write_text(CONTAINER_LINKS.format(plant_links=plant_links))
    subprocess.run([fmucontainer, "-container", "closed_loop.csv:0.001", "-no-auto-input",
                    "-no-auto-output", "-no-auto-link"], cwd=tmp_path, check=True,
                   capture_output=True, timeout=300)
    run = subprocess.run([str(BIN / "fmpy"), "simulate", "closed_loop.fmu", "--stop-time", "18",
                          "--output-interval", "0.01", "--output-file", "out.csv"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    out = np.genfromtxt(tmp_path / "out.csv", delimiter=",", names=True)
    assert out["time"][-1] == pytest.approx(18.0)
    # SpeedReference's default profile is speed_profile's: 0 -> 1 m/s -> 0 over 18 s
    assert out["vx_ref"].max() == pytest.approx(1.0)
    # the container exchanges FMI 2.0 FMUs as Jacobi does (every FMU steps from the step's
    # start values): its flight is the orchestrator's Jacobi run of speed_profile at the same
    # 1 ms step. fmu_manipulation_toolbox 2.0 passes FMI 3.0 FMUs their inputs as each one
    # steps, in the listed order (controller, plant, reference): the Gauss-Seidel run (measured:
    # equal to 1e-9 to it, 3.2e-4 m/s from the Jacobi one)
    from fwmav_cosim.master import run_scenario
    from fwmav_cosim.scenario import load_scenario, resolve_scenario_path, with_overrides
    scenario = with_overrides(load_scenario(resolve_scenario_path("speed_profile"), fmu_dir=FMU_DIR,
                                            fmu_kind="python"),
                              algorithm="jacobi" if fmi_version == 2 else "gauss-seidel",
                              step=1e-3, stepping="fixed", fmi_version=fmi_version)
    reference = run_scenario(scenario)
    index = np.searchsorted(reference.time, out["time"] - 1e-9)
    np.testing.assert_allclose(reference.time[index], out["time"], atol=1e-9)
    for name in ("vx_mean", "chi_mean"):
        np.testing.assert_allclose(out[name], reference.column(f"plant.{name}")[index],
                                   rtol=0, atol=1e-9, err_msg=name)
    # and it tracks: docs/scenarios.md's speed_profile figures (fixed 1 ms) are 0.040 m/s, 1.10 deg
    settled = out["time"] >= 1.0
    vx_error = np.abs(out["vx_mean"] - out["vx_ref"])[settled]
    chi_error = np.degrees(np.abs(out["chi_mean"] - out["chi_ref"]))[settled]
    assert vx_error.max() < 0.06 and chi_error.max() < 2.0, (vx_error.max(), chi_error.max())
    assert abs(out["vx_mean"][-1]) < 0.01


# ---- valgrind -----------------------------------------------------------------------------------

def test_valgrind_finds_no_invalid_access_in_our_library(tmp_path):
    if not shutil.which("valgrind"):
        pytest.skip("valgrind is not installed (Debian package valgrind)")
    log = tmp_path / "valgrind.log"
    # without numba the plant is plain Python: the same export layer, minutes less under
    # valgrind (LLVM's JIT is slow there and not what is checked)
    env = {**os.environ, "FWMAV_NO_NUMBA": "1", "PYTHONMALLOC": "malloc"}
    run = subprocess.run(["valgrind", f"--log-file={log}", str(BIN / "fmpy"), "simulate",
                          str(FMU_DIR / "FwmavPlant.fmu"), "--stop-time", "0.01",
                          "--output-file", os.devnull], env=env, capture_output=True,
                         text=True, timeout=1200)
    assert run.returncode == 0, run.stderr[-3000:]
    text = log.read_text()
    assert "ERROR SUMMARY" in text
    blocks = re.split(r"\n==\d+== \n", text)
    ours = [b for b in blocks if re.search(r"Invalid (read|write)", b)
            and "binaries/linux64/FwmavPlant.so" in b]
    assert not ours, "\n\n".join(ours[:3])


def test_every_variable_type_round_trips_through_the_export_layer():
    """Real, Integer and String values set through FMI are read back through FMI."""
    from fmu_harness import open_fmu
    checked = set()
    for name in ("FwmavPlant", "SpeedReference"):
        inst = open_fmu(FMU_DIR / f"{name}.fmu")
        try:
            for var in inst.md.modelVariables:
                if var.causality not in ("parameter", "input"):
                    continue
                vr = [var.valueReference]
                if var.type == "Real":
                    value = 0.125          # or inside the declared range (issue 18)
                    if var.min is not None and not float(var.min) <= value <= float(var.max):
                        value = (float(var.min) + float(var.max)) / 2
                    inst.call("setReal", vr, [value])
                    assert inst.call("getReal", vr) == [value], var.name
                elif var.type == "Integer":
                    inst.call("setInteger", vr, [42])
                    assert inst.call("getInteger", vr) == [42], var.name
                elif var.type == "String":
                    inst.call("setString", vr, ["0:0, 1:0.5"])
                    assert inst.call("getString", vr) == [b"0:0, 1:0.5"], var.name
                checked.add(var.type)
            inst.call("exitInitializationMode")      # close() terminates: not from init mode
        finally:
            inst.close()
    assert checked == {"Real", "Integer", "String"}


SAME_NAME_SCRIPT = '''from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class Same(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = {value}
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, t, h):
        return True
'''


def test_two_fmus_whose_scripts_share_a_file_name_load_side_by_side(tmp_path):
    """pythonfmu's own library imports the script by file name, so the second FMU would get
    the first one's class; the export layer loads each under a name of its own."""
    from fmpy import simulate_fmu
    from fwmav_fmu.slaves.packaging import install_export_layer
    fmus = []
    for folder, value in (("a", 1.0), ("b", 2.0)):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "Same.py").write_text(SAME_NAME_SCRIPT.format(value=value))
        subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", "Same.py", "-d", "out"],
                       cwd=tmp_path / folder, check=True, capture_output=True, timeout=300)
        fmu = tmp_path / folder / "out" / "Same.fmu"
        install_export_layer(fmu)
        fmus.append(fmu)
    values = [simulate_fmu(str(f), stop_time=0.01, output_interval=0.01)["y"][-1] for f in fmus]
    assert values == [1.0, 2.0]


UNLOAD_THEN_ANOTHER = """if True:
    import sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    def slave(path, name):
        md = read_model_description(path)
        return FMU2Slave(guid=md.guid, unzipDirectory=extract(path), instanceName=name,
                         modelIdentifier=md.coSimulation.modelIdentifier)
    a, b = slave(sys.argv[1], "a"), slave(sys.argv[2], "b")
    a.instantiate(); a.freeInstance(); a.freeLibrary()
    b.instantiate(); b.setupExperiment(startTime=0.0)
    b.enterInitializationMode(); b.exitInitializationMode()
    b.doStep(0.0, 0.01); b.terminate(); b.freeInstance(); b.freeLibrary()
    print("done")
"""


@pytest.mark.parametrize("first, second", [("SpeedReference", "GustWind"),
                                           ("FwmavPlant", "FwmavController")])
def test_an_fmu_instantiated_after_another_binary_was_unloaded_runs(first, second):
    """Issue 26, item 1: the process-wide entry queue's capsule was named by a string
    constant of the binary that made it; once that binary was unloaded (fmpy's
    freeLibrary), the next binary's first call compared its name with unmapped memory
    (SIGSEGV, exit -11 in fmpy). The name now lives as long as the process."""
    run = subprocess.run([sys.executable, "-c", UNLOAD_THEN_ANOTHER, str(FMU_DIR / f"{first}.fmu"),
                          str(FMU_DIR / f"{second}.fmu")], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0 and "done" in run.stdout, (run.returncode, run.stderr[-2000:])
