"""What the slaves share: port registration from :mod:`interface`, input checks, the
FMU-state round trip, and messages that name the variable and the value."""
import copy
import json
import math
from pathlib import Path

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

_CAUSALITY = {"input": Fmi2Causality.input, "output": Fmi2Causality.output,
              "parameter": Fmi2Causality.parameter}


class SlaveError(Exception):
    """Bad input or parameter: logged as fmi2Error with the variable and value."""


class ThinSlave(Fmi2Slave):
    """Registers the ports of a variable table; subclasses implement ``initialize`` and
    ``advance(t, h)`` and list their internal state objects in ``_core_state``."""

    author = "fwmav-cosim"
    license = "MIT"

    def __init__(self, table, **kwargs):
        super().__init__(**kwargs)
        self.resources_dir = Path(self.resources) if self.resources else Path(__file__).parent
        config_file = self.resources_dir / "fwmav_config.json"
        self.config = json.loads(config_file.read_text()) if config_file.exists() else {}
        starts = self.config.get("start", {})
        self._table = table
        for name, causality, _unit, description in table:
            start = starts.get(name, 0.0)
            if causality == "output":
                setattr(self, name, float(start))
                var = Real(name, causality=_CAUSALITY[causality], description=description,
                           variability=Fmi2Variability.continuous)
            elif causality == "input":
                setattr(self, name, float(start))
                var = Real(name, causality=_CAUSALITY[causality], description=description,
                           variability=Fmi2Variability.continuous, start=float(start))
            else:
                setattr(self, name, float(start))
                var = Real(name, causality=_CAUSALITY[causality], description=description,
                           variability=Fmi2Variability.fixed, start=float(start))
            self.register_variable(var)
        self.started = False

    def register_integer_parameter(self, spec, start):
        name, _, _, description = spec
        setattr(self, name, int(start))
        self.register_variable(Integer(name, causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed, description=description,
                                       start=int(start)))

    def register_string_parameter(self, spec, start):
        name, _, _, description = spec
        setattr(self, name, str(start))
        self.register_variable(String(name, causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed, description=description,
                                      start=str(start)))

    # ---- checks and messages
    def fail(self, message):
        self.log(f"{self.instance_name}: {message}", status=Fmi2Status.error, category="logStatusError")
        raise SlaveError(message)

    def require_finite(self, names):
        values = [getattr(self, name) for name in names]
        try:
            if math.isfinite(sum(values)):
                return                          # the common case, in one test
        except TypeError:
            pass
        for name, value in zip(names, values):
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                self.fail(f"{name} = {value!r}: must be a finite number")

    # ---- FMI calls
    def exit_initialization_mode(self):
        try:
            self.initialize()
        except SlaveError:
            raise
        except Exception as exc:                      # a physics error: name it, then fail
            self.fail(f"initialisation failed: {exc}")

    def do_step(self, current_time, step_size):
        if step_size <= 0:
            self.fail(f"step_size = {step_size!r}: must be > 0")
        try:
            self.advance(current_time, step_size)
        except SlaveError:
            return False
        except Exception as exc:
            self.log(f"{self.instance_name}: t = {current_time:g} s: {exc}",
                     status=Fmi2Status.error, category="logStatusError")
            return False
        return True

    def _core_state(self):
        return {}

    def _set_core_state(self, state):
        pass

    def _get_fmu_state(self):
        values = {name: getattr(self, name) for name, *_ in self._table}
        return copy.deepcopy({"values": values, "started": self.started, "core": self._core_state()})

    def _set_fmu_state(self, state):
        state = copy.deepcopy(state)
        for name, value in state["values"].items():
            setattr(self, name, value)
        self.started = state["started"]
        self._set_core_state(state["core"])
