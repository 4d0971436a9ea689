"""Serialized FMU states (canSerializeFMUstate, serial.c): for every FMU of both kinds (the
Python FMUs, the portable C FMUs) and both FMI versions, a state serialized after N steps
and deserialized into the same instance and into a fresh one flies the next M steps
bit-identically; a blob that is truncated, padded, has another magic, is another model's or
is corrupted is refused with an error status and a log line, and the instance goes on.
Through fmpy, and through a C host (tests/native_host/serial_host.c) that writes the blob to
a file in one process and reads it in another."""
import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy import fmi2, fmi3
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = {("python", 2): ROOT / "fmus", ("python", 3): ROOT / "fmus" / "fmi3",
           ("portable", 2): ROOT / "fmus" / "portable", ("portable", 3): ROOT / "fmus" / "portable" / "fmi3"}
MODELS = ("FwmavPlant", "FwmavController", "TrimController", "FixedGainController",
          "FwmavSampledLQR", "SpeedReference", "GustWind")
CASES = [(kind, version, model) for (kind, version) in FOLDERS for model in MODELS]
N, M, H = 12, 12, 1e-3


def _id(case):
    return "-".join(map(str, case))


@pytest.fixture(scope="module")
def extracted(tmp_path_factory):
    cache = {}

    def get(kind, version, model):
        key = (kind, version, model)
        if key not in cache:
            fmu = FOLDERS[(kind, version)] / f"{model}.fmu"
            if not fmu.exists():
                pytest.skip(f"{fmu} not built (python build.py fmus)")
            folder = tmp_path_factory.mktemp(f"{kind}{version}{model}")
            with zipfile.ZipFile(fmu) as z:
                z.extractall(folder)
            cache[key] = (folder, read_model_description(str(fmu)))
        return cache[key]
    return get


class Slave:
    """One instance through fmpy, its log lines recorded."""

    def __init__(self, extracted, case, name):
        kind, version, model = case
        folder, md = extracted(*case)
        self.version, self.md, self.lines = version, md, []
        self.outputs = [v.valueReference for v in md.modelVariables
                        if v.causality == "output" and v.type in ("Real", "Float64")]
        common = dict(guid=md.guid if version == 2 else md.instantiationToken,
                      unzipDirectory=str(folder), modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=name)
        if version == 2:
            self.fmu = FMU2Slave(**common)

            def logger(env, instance, status, category, message):
                self.lines.append((status, message.decode(errors="replace")))
            self._callbacks = fmi2.fmi2CallbackFunctions()
            self._callbacks.logger = fmi2.fmi2CallbackLoggerTYPE(logger)
            self._callbacks.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmi2.calloc)
            self._callbacks.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmi2.free)
            self.fmu.instantiate(callbacks=self._callbacks)
            self.fmu.setupExperiment(startTime=0.0)
        else:
            self.fmu = FMU3Slave(**common)

            def log3(env, status, category, message):
                self.lines.append((status, message.decode(errors="replace")))
            self.fmu.instantiate(logMessage=log3)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.t = 0.0

    def get_state(self):
        return self.fmu.getFMUstate() if self.version == 2 else self.fmu.getFMUState()

    def set_state(self, state):
        (self.fmu.setFMUstate if self.version == 2 else self.fmu.setFMUState)(state)

    def serialize(self, state):
        return (self.fmu.serializeFMUstate if self.version == 2 else self.fmu.serializeFMUState)(state)

    def deserialize(self, blob):
        return (self.fmu.deSerializeFMUstate if self.version == 2 else self.fmu.deserializeFMUState)(blob)

    def outputs_now(self):
        get = self.fmu.getReal if self.version == 2 else self.fmu.getFloat64
        return list(get(self.outputs))

    def fly(self, steps):
        trace = []
        for _ in range(steps):
            self.fmu.doStep(currentCommunicationPoint=self.t, communicationStepSize=H)
            self.t = self.t + H
            trace.append(self.outputs_now())
        return trace

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.mark.parametrize("case", CASES, ids=_id)
def test_a_serialized_state_flies_on_bit_identically_in_the_same_and_a_fresh_instance(extracted, case):
    a = Slave(extracted, case, "a")
    a.fly(N)
    t_saved = a.t
    blob = a.serialize(a.get_state())
    assert blob[:8] == b"FWMAVST\x1a"
    expected = a.fly(M)
    # (a) the same instance
    a.set_state(a.deserialize(blob))
    a.t = t_saved
    assert a.fly(M) == expected
    # (b) a fresh instance of the same FMU, which serializes the state back to the same bytes
    b = Slave(extracted, case, "b")
    state = b.deserialize(blob)
    assert b.serialize(state) == blob
    b.set_state(state)
    b.t = t_saved
    assert b.fly(M) == expected
    a.free()
    b.free()


def _other_model(model):
    return "GustWind" if model != "GustWind" else "SpeedReference"


def _bad_blobs(blob, other):
    flipped = bytearray(blob)
    flipped[0] ^= 1
    corrupted = bytearray(blob)
    corrupted[-1] ^= 0x40
    return {"too short": blob[:20], "truncated": blob[:-1], "padded": blob + b"\0",
            "flipped magic": bytes(flipped), "another model": other, "corrupted": bytes(corrupted),
            "another version": blob[:8] + b"\x63" + blob[9:]}


@pytest.mark.parametrize("case", CASES, ids=_id)
def test_a_blob_of_another_model_size_or_format_is_refused_and_the_instance_goes_on(extracted, case):
    kind, version, model = case
    other = Slave(extracted, (kind, version, _other_model(model)), "other")
    other.fly(2)
    other_blob = other.serialize(other.get_state())
    other.free()
    a = Slave(extracted, case, "a")
    a.fly(3)
    blob = a.serialize(a.get_state())
    t_saved = a.t
    expected = a.fly(3)
    for what, bad in _bad_blobs(blob, other_blob).items():
        before = len(a.lines)
        with pytest.raises(Exception, match="(?i)error|status 3"):
            a.deserialize(bad)
        new = [text for status, text in a.lines[before:] if status == 3]
        # an FMI 2.0 logger gets "%s" and the text as a variadic argument, which ctypes does
        # not read: the C host below reads the FMI 2.0 text
        assert len(new) == 1 and (version == 2 or "refused" in new[0]), (what, a.lines[before:])
    a.fly(1)                                   # still stepping
    a.set_state(a.deserialize(blob))          # and a good blob still reads
    a.t = t_saved
    assert a.fly(3) == expected
    a.free()


def test_every_fmu_says_it_can_serialize_its_state():
    for (kind, version), folder in FOLDERS.items():
        for model in MODELS:
            fmu = folder / f"{model}.fmu"
            if fmu.exists():
                with zipfile.ZipFile(fmu) as z:
                    text = z.read("modelDescription.xml").decode()
                flag = "canSerializeFMUstate" if version == 2 else "canSerializeFMUState"
                assert f'{flag}="true"' in text, fmu


# ---- a C host: serialize -> file in one process, file -> deserialize in another ---------------

@pytest.fixture(scope="module")
def serial_host(tmp_path_factory):
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if not cc:
        pytest.skip("no C compiler")
    from fwmav_fmu.slaves.native import fmi_headers
    out = tmp_path_factory.mktemp("serial_host") / "serial_host"
    done = subprocess.run([cc, "-std=c11", "-O2", "-Wall", "-Wextra", "-Werror",
                           f"-I{fmi_headers()}", "-o", str(out),
                           str(ROOT / "tests" / "native_host" / "serial_host.c"), "-ldl"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return out


def _host(serial_host, folder, md, mode, blob, steps):
    vr = next(v.valueReference for v in md.modelVariables if v.causality == "output")
    return subprocess.run([str(serial_host), mode, str(folder), md.coSimulation.modelIdentifier,
                           md.guid, str(vr), str(blob), str(steps)],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("case", [c for c in CASES if c[1] == 2 and c[2] in
                                  ("FwmavPlant", "FwmavController", "SpeedReference")], ids=_id)
def test_a_c_host_reads_back_a_blob_written_by_another_process(serial_host, extracted, tmp_path, case):
    folder, md = extracted(*case)
    blob = tmp_path / "state.bin"
    saved = _host(serial_host, folder, md, "save", blob, M)
    assert saved.returncode == 0, saved.stdout + saved.stderr
    loaded = _host(serial_host, folder, md, "load", blob, M)
    assert loaded.returncode == 0, loaded.stdout + loaded.stderr
    values = [line for line in saved.stdout.splitlines() if line.startswith("value ")]
    assert len(values) == M and values == [line for line in loaded.stdout.splitlines()
                                           if line.startswith("value ")]
    blob.write_bytes(blob.read_bytes()[:-3])                  # truncated: refused, host goes on
    refused = _host(serial_host, folder, md, "load", blob, M)
    assert refused.returncode == 4, refused.stdout + refused.stderr
    assert "fmi2DeSerializeFMUstate: refused: the blob is" in refused.stdout, refused.stdout
