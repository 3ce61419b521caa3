"""FMI: the fmpy slave adapter, the FMU build pipeline, role mapping of third-party FMUs, FMU checks."""
