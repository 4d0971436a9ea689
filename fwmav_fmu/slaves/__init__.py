"""The FMU slaves (thin adapters, :mod:`.adapters`, over an FMI 2.0 family on pythonfmu and an
FMI 3.0 family on pythonfmu3), the FMUs' native layer and their packaging. The only part of
fwmav_fmu that knows FMI."""
