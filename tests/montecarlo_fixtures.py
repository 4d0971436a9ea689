"""What the Monte Carlo tests share: the real FMUs they need and the scenario they fly, the
closed loop with a 1-cosine gust source, to which each test file appends its own
``[montecarlo]`` table."""
from pathlib import Path

import pytest

FMU_DIR = Path(__file__).resolve().parent.parent / "fmus"
REAL = ("FwmavPlant", "FwmavController", "SpeedReference", "GustWind")
requires_real_fmus = pytest.mark.skipif(
    not all((FMU_DIR / f"{n}.fmu").is_file() for n in REAL),
    reason="real FMUs (with GustWind) not built: run build.py")


def gust_loop_toml(name, stop_time, fmus=FMU_DIR, u_start_perturbation=None):
    """The scenario without its ``[montecarlo]`` table."""
    perturb = ("" if u_start_perturbation is None else
               f"[fmus.plant.perturb]\nu_start = {u_start_perturbation!r}\n")
    return f"""
name = "{name}"
stop_time = {stop_time!r}
step = 0.05
stepping = "events"
[fmus.plant]
path = "{fmus}/FwmavPlant.fmu"
{perturb}[fmus.controller]
path = "{fmus}/FwmavController.fmu"
[fmus.reference]
path = "{fmus}/SpeedReference.fmu"
[fmus.reference.start]
profile = "0:0, 5:0"
[fmus.wind]
role = "extra"
path = "{fmus}/GustWind.fmu"
[fmus.wind.start]
shape = "one_minus_cosine"
start_time = 0.5
duration = 0.5
[[connections]]
from = "wind.wind_x"
to = "plant.wind_x"
[bounds]
max_speed = 5.0
"""
