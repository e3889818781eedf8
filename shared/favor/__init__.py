"""FAVORITE: instruction-guided full-body object rearrangement.

The library core shared by the CLI, the gateway and every worker.  Nothing in
this package imports fastapi or redis: the science runs in-process.
"""

__version__ = "0.1.0"
