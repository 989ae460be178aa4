"""The ``slungsim`` command line; the simulation's Python API is ``sim_core``."""
