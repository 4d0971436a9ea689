"""What the slaves share: port registration from :mod:`interface`, input checks, the
FMU-state round trip, and messages that name the variable and the value."""
import copy
import json
import math
import operator
import warnings
from pathlib import Path

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

_CAUSALITY = {"input": Fmi2Causality.input, "output": Fmi2Causality.output,
              "parameter": Fmi2Causality.parameter}


class RoundTripReal(Real):
    """pythonfmu's Real, whose start value is written so that it reads back exactly
    (``repr``; pythonfmu writes ``%.16g``, so a host applying the XML start values would
    run about 1e-15 away from the FMU's own defaults)."""

    def to_xml(self):
        element = super().to_xml()
        if self.start is not None:
            element.find("Real").set("start", repr(float(self.start)))
        return element


class SlaveError(Exception):
    """Bad input or parameter: logged as fmi2Error with the variable and value."""

    fmi_logged = True   # already logged by ThinSlave.fail: the export layer adds nothing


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
        self._real_cache = {}
        for name, causality, _unit, description in table:
            start = starts.get(name, 0.0)
            if causality == "output":
                setattr(self, name, float(start))
                var = RoundTripReal(name, causality=_CAUSALITY[causality], description=description,
                           variability=Fmi2Variability.continuous)
            elif causality == "input":
                setattr(self, name, float(start))
                var = RoundTripReal(name, causality=_CAUSALITY[causality], description=description,
                           variability=Fmi2Variability.continuous, start=float(start))
            else:
                setattr(self, name, float(start))
                var = RoundTripReal(name, causality=_CAUSALITY[causality], description=description,
                           variability=Fmi2Variability.fixed, start=float(start))
            self.register_variable(var)
        self.started = False
        self._outputs = tuple(name for name, causality, *_ in table if causality == "output")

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

    # ---- value access: pythonfmu's get_real/set_real look each variable up and call its
    # getter; the master asks for the same lists of value references at every step, so the
    # attribute names are resolved once per list (all Real ports here read attributes)
    def _real_names(self, vrs):
        key = tuple(vrs)
        names = self._real_cache.get(key)
        if names is None:
            for vr in key:
                if not isinstance(self.vars[vr], Real):
                    raise TypeError(f"Variable with valueReference={vr} is not of type Real!")
            names = [self.vars[vr].local_name for vr in key]
            getter = operator.attrgetter(*names) if len(names) > 1 else None
            self._real_cache[key] = names = (names, getter)
        return names

    def get_real(self, vrs):
        names, getter = self._real_names(vrs)
        if getter is None:
            return [float(getattr(self, name)) for name in names]
        return [float(v) for v in getter(self)]

    def set_real(self, vrs, values):
        names, _ = self._real_names(vrs)
        for name, value in zip(names, values):
            setattr(self, name, value)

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

    def warn(self, message):
        """Log ``message`` with status fmi2Warning (the step still succeeds)."""
        self.log(f"{self.instance_name}: warning: {message}", status=Fmi2Status.warning,
                 category="logStatusWarning")

    def _relay(self, caught, where):
        # Python warnings of the physics (a reference outside the schedule, J outside the
        # coefficient table, ...) become FMI log messages with status warning
        for w in caught:
            self.warn(f"{where}{w.message}")

    def check_outputs(self):
        """fmi2Error unless every Real output is finite (a finite but absurd input can
        overflow the computation; the importer must not receive NaN or inf)."""
        values = [getattr(self, name) for name in self._outputs]
        if math.isfinite(sum(values)):
            return
        for name, value in zip(self._outputs, values):
            if not math.isfinite(value):
                self.fail(f"output {name} = {value!r} is not finite: an input or parameter "
                          "is out of the range the model can compute")

    # ---- FMI calls
    def exit_initialization_mode(self):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                self.initialize()
                self.check_outputs()
            except SlaveError:
                raise
            except Exception as exc:                      # a physics error: name it, then fail
                self.fail(f"initialisation failed: {exc}")
            finally:
                self._relay(caught, "initialisation: ")

    def do_step(self, current_time, step_size):
        if not step_size > 0:
            self.log(f"{self.instance_name}: step_size = {step_size!r}: must be > 0",
                     status=Fmi2Status.error, category="logStatusError")
            return False
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                self.advance(current_time, step_size)
                self.check_outputs()
            except SlaveError:
                return False
            except Exception as exc:
                self.log(f"{self.instance_name}: t = {current_time:g} s: {exc}",
                         status=Fmi2Status.error, category="logStatusError")
                return False
            finally:
                if caught:
                    self._relay(caught, f"t = {current_time:g} s: ")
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
