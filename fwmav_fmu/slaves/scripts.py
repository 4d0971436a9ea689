"""The slave script of each FMU, written into its resources by the packaging: one adapter of
:mod:`.adapters` (and a law, for the controllers) over the family of the FMI version. The
script is what pythonfmu / pythonfmu3 build from and what the export layer loads."""

SLAVES = {
    "FwmavPlant": ("PlantAdapter",),
    "FwmavController": ("ScheduledLaw", "ControllerAdapter"),
    "TrimController": ("TrimLaw", "ControllerAdapter"),
    "FixedGainController": ("FixedGainLaw", "ControllerAdapter"),
    "FwmavSampledLQR": ("SampledLaw", "ControllerAdapter"),
    "SpeedReference": ("ReferenceAdapter",),
    "GustWind": ("GustAdapter",),
}
"""model name -> the mixins of its slave class, before the family (the MRO's order)."""

FAMILIES = {2: ("slaves.base", "ThinSlave"),
            3: ("slaves.fmi3_base", "ThinSlave3")}
"""FMI major version -> (module in fwmav_fmu, class) of the family a slave is mixed with."""

_TEMPLATE = '''"""{name}: the FMI {version}.0 Co-Simulation slave of this FMU, {bases_doc}
(written by fwmav_fmu/slaves/scripts.py; the physics is in fwmav_fmu)."""
import importlib.util
from pathlib import Path

_here = Path(__file__).parent
# fwmav_boot.py by path, never from sys.modules (where another FMU's build could be): it
# imports this FMU's own build of fwmav_fmu
_spec = importlib.util.spec_from_file_location("fwmav_boot", _here / "fwmav_boot.py")
fwmav_boot = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fwmav_boot)
adapters, family = fwmav_boot.modules(_here, "slaves.adapters", "{family_module}")


class {name}({bases}{builder_note}):
    description = adapters.{first}.description
'''

_PYTHONFMU3_NOTE = (",\n        # a pythonfmu3 Fmi3Slave: its builder finds the slave class by that word"
                    "\n        ")
"""pythonfmu3's builder finds the slave class with a regular expression that wants the word
Fmi3Slave among the bases (builder.get_class_name); the family's name is ThinSlave3."""


def slave_script(name, fmi_version=2):
    """The source of model ``name``'s slave script for FMI ``fmi_version`` (2 or 3)."""
    if name not in SLAVES:
        raise KeyError(f"{name!r}: not one of the project's slaves ({', '.join(SLAVES)})")
    if fmi_version not in FAMILIES:
        raise ValueError(f"fmi_version = {fmi_version!r}: must be 2 or 3")
    mixins = SLAVES[name]
    family_module, family = FAMILIES[fmi_version]
    bases = ", ".join((*(f"adapters.{m}" for m in mixins), f"family.{family}"))
    return _TEMPLATE.format(name=name, version=fmi_version,
                            family_module=family_module, bases=bases,
                            bases_doc=" over ".join(mixins + (family,)), first=mixins[0],
                            builder_note=_PYTHONFMU3_NOTE if fmi_version == 3 else "")
