"""pythonfmu adapters (thin) and their packaging. The only part of fwmav_fmu that knows FMI."""
