"""The ``hil`` command line (one module per command family)."""
