"""What the sensitivity tests share: the closed-form test FMU (``campaign_fixtures/
ClosedFormModel.py``, packaged as the project packages its slaves: ``pythonfmu build``, then
our native export layer) and a one-step scenario around it, whose metrics are its outputs."""
import math
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
SCRIPT = HERE / "campaign_fixtures" / "ClosedFormModel.py"

ISHIGAMI_S1 = {"model.x1": 0.3139, "model.x2": 0.4424, "model.x3": 0.0, "model.x4": 0.0}
ISHIGAMI_ST = {"model.x1": 0.5576, "model.x2": 0.4424, "model.x3": 0.2437, "model.x4": 0.0}
"""Analytic Sobol' indices of the Ishigami function, a = 7, b = 0.1, x_i uniform on
[-pi, pi] (Ishigami & Homma 1990; Saltelli et al. 2008, section 4.9)."""

LINEAR_RANGES = {"model.x1": (0.0, 1.0), "model.x2": (-1.0, 3.0), "model.x3": (2.0, 2.5),
                 "model.x4": (0.0, 10.0)}
LINEAR_COEFFICIENTS = {"model.x1": 2.0, "model.x2": -3.0, "model.x3": 0.5, "model.x4": 0.0}


def build_closed_form_fmu(out_dir):
    """``ClosedFormModel.fmu`` in ``out_dir`` (built once)."""
    from fwmav_fmu.slaves.packaging import install_export_layer
    out_dir = Path(out_dir)
    fmu = out_dir / "ClosedFormModel.fmu"
    if not fmu.exists():
        out_dir.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(SCRIPT), "-d",
                        str(out_dir)], check=True, capture_output=True, cwd=out_dir)
        install_export_layer(fmu)
    return fmu


@pytest.fixture(scope="session")
def closed_form_fmu(tmp_path_factory):
    return build_closed_form_fmu(tmp_path_factory.getbasetemp() / "closed_form_fmu")


def closed_form_toml(fmu, table, name="closed_form"):
    """A one-step scenario of the closed-form FMU (role ``extra``) with ``table`` (the
    ``[sensitivity]`` or ``[montecarlo]`` TOML) appended."""
    return f"""
name = "{name}"
stop_time = 0.01
step = 0.01
stepping = "fixed"
[fmus.model]
role = "extra"
path = "{Path(fmu).as_posix()}"
{table}
"""


def ishigami_parameters(table="sensitivity"):
    pi = repr(math.pi)
    return "".join(f'"model.x{i}" = {{ dist = "uniform", low = -{pi}, high = {pi} }}\n'
                   for i in range(1, 5))


def linear_parameters():
    return "".join(f'"{n}" = {{ dist = "uniform", low = {lo!r}, high = {hi!r} }}\n'
                   for n, (lo, hi) in LINEAR_RANGES.items())


def interrupt_after_first_part(command, parts, cwd, env, timeout=120):
    """Start ``python -m fwmav_cosim COMMAND...`` in its own process group, send SIGINT
    (Ctrl-C in a terminal) once a part is on disk; returns (exit code, stderr, indices of the
    runs on disk)."""
    import os
    import signal
    import time

    import pyarrow.parquet as pq
    proc = subprocess.Popen([sys.executable, "-m", "fwmav_cosim", *command], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + timeout
        while not (parts.is_dir() and any(parts.glob("part-*.parquet"))):
            assert proc.poll() is None, proc.communicate()[1][-3000:]
            assert time.monotonic() < deadline, f"no run finished within {timeout} s"
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    done = [i for p in sorted(parts.glob("part-*.parquet"))
            for i in pq.read_table(p).column("index").to_pylist()]
    return proc.returncode, stderr, done
