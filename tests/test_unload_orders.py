"""Issue 26, item 1: nothing that outlives an unloaded binary points into it. Our FMU binaries
loaded, used and unloaded (fmpy's freeLibrary: dlclose) in every order a host uses: A then
B, B then A, both loaded and unloaded in either order before a third runs, the same binary
reloaded, a thread that used an FMU and ends after its binary is unloaded (its thread-local
destructors must not jump into unmapped code), an instance of A alive while B is unloaded,
and a normal interpreter exit after all of it (atexit handlers). Each order runs in a fresh
process; a crash there is a non-zero exit code, never this process's. Python and portable
FMUs, FMI 2.0."""
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = Path(os.environ.get("FWMAV_TEST_FMU_DIR", ROOT / "fmus"))
NAMES = ("FwmavPlant", "FwmavController", "SpeedReference", "GustWind")
KINDS = {"python": FMU_DIR, "portable": FMU_DIR / "portable"}
missing = [n for n in NAMES if not (FMU_DIR / f"{n}.fmu").is_file()]
pytestmark = pytest.mark.skipif(bool(missing), reason=f"FMUs not built in {FMU_DIR}: run build.py")

HOST = """if True:
    import sys, threading
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    class Fmu:
        def __init__(self, path, name):
            self.md = read_model_description(path)
            self.folder = extract(path)
            self.name = name
            self.loaded = None

        def load(self):
            md = self.md
            self.loaded = FMU2Slave(guid=md.guid, unzipDirectory=self.folder,
                                    instanceName=self.name,
                                    modelIdentifier=md.coSimulation.modelIdentifier)

        def instantiate(self):
            s = self.loaded
            self.t = 0.0
            s.instantiate()
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode(); s.exitInitializationMode()

        def run(self, steps=3):
            for _ in range(steps):
                self.loaded.doStep(self.t, 0.01)
                self.t += 0.01

        def free(self):
            self.loaded.terminate(); self.loaded.freeInstance()

        def unload(self):
            self.loaded.freeLibrary()
            self.loaded = None

        def fly(self):
            self.load(); self.instantiate(); self.run(); self.free(); self.unload()

    a, b, c = (Fmu(p, n) for p, n in zip(sys.argv[2:5], "abc"))
    order = sys.argv[1]
    if order == "a_then_b":
        a.fly(); b.fly()
    elif order == "b_then_a":
        b.fly(); a.fly()
    elif order in ("both_unloaded_ab", "both_unloaded_ba"):
        a.load(); b.load(); a.instantiate(); b.instantiate(); a.run(); b.run()
        a.free(); b.free()
        first, second = (a, b) if order.endswith("ab") else (b, a)
        first.unload(); second.unload()
        c.fly()
    elif order == "reload":
        for _ in range(3):
            a.fly()
        b.fly()
    elif order == "instance_alive_while_another_unloads":
        a.load(); a.instantiate(); a.run()
        b.fly()                         # B loaded, used, unloaded while A's instance lives
        a.run(); a.free(); a.unload()
        c.fly()
    elif order == "thread_ends_after_unload":
        used, unloaded = threading.Event(), threading.Event()
        def worker():
            a.load(); a.instantiate(); a.run(); a.free()
            used.set()
            unloaded.wait(60)           # the thread outlives A's binary
        t = threading.Thread(target=worker)
        t.start()
        used.wait(60)
        a.unload()
        unloaded.set()
        t.join(60)
        b.fly()
        t2 = threading.Thread(target=c.fly)   # a new thread after it all
        t2.start(); t2.join(60)
    else:
        raise SystemExit(f"unknown order {order}")
    print("done", order)
"""

ORDERS = ("a_then_b", "b_then_a", "both_unloaded_ab", "both_unloaded_ba", "reload",
          "instance_alive_while_another_unloads", "thread_ends_after_unload")


@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("order", ORDERS)
def test_every_unload_order_runs_and_exits_cleanly(order, kind):
    folder = KINDS[kind]
    paths = [str(folder / f"{n}.fmu") for n in ("SpeedReference", "GustWind", "FwmavPlant")]
    if not all(Path(p).is_file() for p in paths):
        pytest.skip(f"{kind} FMUs not built in {folder}")
    run = subprocess.run([sys.executable, "-c", HOST, order, *paths], capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0 and f"done {order}" in run.stdout, \
        (order, kind, run.returncode, run.stderr[-3000:])


LEFT_BEHIND = """if True:
    import json, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    before, attrs, path = set(sys.modules), set(dir(sys)), list(sys.path)
    for p in sys.argv[1:]:
        md = read_model_description(p)
        s = FMU2Slave(guid=md.guid, unzipDirectory=extract(p), instanceName="x",
                      modelIdentifier=md.coSimulation.modelIdentifier)
        s.instantiate(); s.setupExperiment(startTime=0.0)
        s.enterInitializationMode(); s.exitInitializationMode()
        s.doStep(0.0, 0.01); s.terminate(); s.freeInstance(); s.freeLibrary()
    print(json.dumps(dict(modules=sorted(set(sys.modules) - before),
                          attrs=sorted(set(dir(sys)) - attrs),
                          path=[x for x in sys.path if x not in path])))
"""


def test_what_remains_in_a_python_host_after_the_last_unload_is_what_the_docs_list():
    """docs/limits.md, "After the last FMU is unloaded": the slave modules and sys.path
    entries go; the FMUs' build of the physics package (_fwmav_fmu_<stamp>.*, numba-compiled,
    not unloadable) and one sys attribute, the entry queue, stay."""
    import json
    paths = [str(FMU_DIR / f"{n}.fmu") for n in ("FwmavPlant", "FwmavController",
                                                  "SpeedReference", "GustWind")]
    run = subprocess.run([sys.executable, "-c", LEFT_BEHIND, *paths], capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    left = json.loads(run.stdout.strip().splitlines()[-1])
    stamp = (zipfile.Path(paths[0]) / "resources" / "fwmav_fmu" / "_stamp.txt").read_text().strip()
    package = f"_fwmav_fmu_{stamp}"
    ours = [m for m in left["modules"] if "fwmav" in m or m.startswith("_fmu")]
    assert ours and all(m == package or m.startswith(package + ".") for m in ours), ours
    assert not any(".slaves.native" in m or "bridge" in m or "boot" in m for m in ours), ours
    assert left["attrs"] == ["_fwmav_cosim_entry_queue_v2"]
    assert left["path"] == []


NO_GC = """if True:
    import gc, sys
    from ctypes import byref
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, \\
        fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, calloc, free
    from pathlib import Path
    path = sys.argv[1]
    md = read_model_description(path)
    folder = extract(path)
    s = FMU2Slave(guid=md.guid, unzipDirectory=folder, instanceName="kept",
                  modelIdentifier=md.coSimulation.modelIdentifier)
    s.instantiate()                     # one instance alive: the binary and bridge stay
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda *a: None)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    uri = (Path(folder) / "resources").as_uri().encode()
    def cycle():
        c = s.fmi2Instantiate(b"cycle", 1, md.guid.encode(), uri, byref(cb), 0, 0)
        assert c, "instantiate failed"
        s.fmi2FreeInstance(c)
    for _ in range(5):
        cycle()                         # warm: caches made
    gc.collect()
    gc.disable()
    before = len(gc.get_objects())
    for _ in range(100):
        cycle()
    print((len(gc.get_objects()) - before) / 100)
"""


@pytest.mark.parametrize("model", ["FwmavPlant", "FwmavController"])
def test_a_freed_slave_goes_at_once_without_the_gc(model):
    """100 instances made and freed beside one kept alive, the host's gc off: the objects
    the gc tracks do not grow (a few per cycle at most). Before, every freed slave was a
    reference cycle (pythonfmu's getter and setter lambdas hold the slave: about 650
    objects a plant) that only a full collection frees, which a C host's interpreter may not
    run for thousands of instances (docs/performance.md, "Memory per load and free cycle")."""
    run = subprocess.run([sys.executable, "-c", NO_GC, str(FMU_DIR / f"{model}.fmu")],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    per_cycle = float(run.stdout.strip().splitlines()[-1])
    assert per_cycle < 5, per_cycle
